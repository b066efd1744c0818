//! The table a robot navigates, from TOML: `softgait route --map`, and the daemon's `map`.
//!
//! ```toml
//! [table]
//! bounds = [0, 0, 300, 200]      # x0, y0, x1, y1, in the rewards' length unit
//! robot_radius = 15
//! [[circle]]
//! center = [150, 100]
//! radius = 40
//! [[polygon]]
//! points = [[200, 20], [240, 20], [240, 60]]
//! ```
//!
//! Parsed into [`planner::route::Map`] and checked by its own rules, so a map that reads is a map
//! the planner takes. Errors name the file, the line and the key (TOML's own), or the obstacle.

use planner::route::{Circle, Map, MapError, Polygon};
use serde::Deserialize;
use std::path::Path;
use thiserror::Error;

/// A map file is a description: a few kB. Anything over this is refused after that much.
pub const MAX_MAP_BYTES: u64 = 1 << 20;

/// Why a map file cannot be used.
#[derive(Debug, Error)]
pub enum MapFileError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Toml {
        path: String,
        #[source]
        source: Box<toml::de::Error>,
    },
    #[error("{path}: {source}")]
    Map {
        path: String,
        #[source]
        source: MapError,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MapFile {
    table: TableFile,
    #[serde(default)]
    circle: Vec<CircleFile>,
    #[serde(default)]
    polygon: Vec<PolygonFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TableFile {
    bounds: [f64; 4],
    robot_radius: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CircleFile {
    center: [f64; 2],
    radius: f64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PolygonFile {
    points: Vec<[f64; 2]>,
}

/// Parses a map's text; `path` names it in errors.
pub fn parse_map(text: &str, path: &str) -> Result<Map, MapFileError> {
    let f: MapFile = toml::from_str(text).map_err(|e| MapFileError::Toml {
        path: path.into(),
        source: Box::new(e),
    })?;
    let map = Map {
        bounds: f.table.bounds,
        robot_radius: f.table.robot_radius,
        circles: f
            .circle
            .into_iter()
            .map(|c| Circle {
                center: c.center,
                radius: c.radius,
            })
            .collect(),
        polygons: f
            .polygon
            .into_iter()
            .map(|p| Polygon { points: p.points })
            .collect(),
        corridor: None,
    };
    map.validate().map_err(|source| MapFileError::Map {
        path: path.into(),
        source,
    })?;
    Ok(map)
}

/// Reads and parses a map file (at most [`MAX_MAP_BYTES`]).
pub fn read_map(path: &Path) -> Result<Map, MapFileError> {
    let name = path.display().to_string();
    let text = crate::config::read_text_bounded(path, MAX_MAP_BYTES).map_err(|source| {
        MapFileError::Read {
            path: name.clone(),
            source,
        }
    })?;
    parse_map(&text, &name)
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = "[table]\nbounds = [0, 0, 300, 200]\nrobot_radius = 15\n\
        [[circle]]\ncenter = [150, 100]\nradius = 40\n\
        [[polygon]]\npoints = [[200, 20], [240, 20], [240, 60]]\n";

    #[test]
    fn a_map_reads_with_its_obstacles() {
        let m = parse_map(GOOD, "m.toml").unwrap();
        assert_eq!(m.bounds, [0.0, 0.0, 300.0, 200.0]);
        assert_eq!(m.circles.len(), 1);
        assert_eq!(m.polygons[0].points.len(), 3);
    }

    #[test]
    fn errors_name_the_line_the_key_or_the_obstacle() {
        let typo = GOOD.replace("radius = 40", "raduis = 40");
        let e = parse_map(&typo, "m.toml").unwrap_err().to_string();
        assert!(
            e.starts_with("m.toml: ") && e.contains("raduis") && e.contains("line 6"),
            "{e}"
        );
        let bad = GOOD.replace("radius = 40", "radius = -4");
        let e = parse_map(&bad, "m.toml").unwrap_err().to_string();
        assert!(e.contains("circle 0"), "{e}");
        let two = GOOD.replace(
            "points = [[200, 20], [240, 20], [240, 60]]",
            "points = [[200, 20], [240, 20]]",
        );
        let e = parse_map(&two, "m.toml").unwrap_err().to_string();
        assert!(e.contains("polygon 0: needs 3"), "{e}");
    }

    #[test]
    fn a_huge_or_missing_file_is_refused() {
        let e = read_map(Path::new("/nonexistent/map.toml")).unwrap_err();
        assert!(matches!(e, MapFileError::Read { .. }), "{e}");
        let e = read_map(Path::new("/dev/zero")).unwrap_err();
        assert!(e.to_string().contains("/dev/zero"), "{e}");
    }
}
