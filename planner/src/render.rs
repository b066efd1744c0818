//! Pictures: the state graph as DOT and SVG with a gait's arcs highlighted (multiplicity and
//! reward on each), and a gait as a strip of states like the paper's figures.

use crate::gait::{Circulation, Gait};
use crate::graph::{Graph, Transition};
use crate::model::{Model, State, StuckLimb};
use crate::rewards::{Reward, Rewards};
use std::fmt::Write as _;

/// A gait as text: `000 -> 111 -> 100 -> 000`; `(empty gait)` for standing still.
pub fn strip_text(model: &Model, gait: &Gait) -> String {
    if gait.is_empty() {
        return "(empty gait)".to_string();
    }
    gait.walk()
        .iter()
        .map(|&s| model.format_state(s))
        .collect::<Vec<_>>()
        .join(" -> ")
}

fn fmt_num(v: f64) -> String {
    let r = (v * 1000.0).round() / 1000.0;
    if r == 0.0 {
        "0".to_string()
    } else {
        format!("{r}")
    }
}

fn reward_label(r: Reward) -> String {
    format!(
        "({}, {}, {})",
        fmt_num(r.dx),
        fmt_num(r.dy),
        fmt_num(r.dtheta)
    )
}

/// Graphviz DOT of the graph. Every state of the model appears; removed states are dashed
/// and grey. Allowed transitions are thin grey arcs (left out above 16 states, where they would
/// hide everything), the gait's are bold with `xk (dx, dy, dtheta)`.
pub fn dot(graph: &Graph, rewards: Option<&Rewards>, gait: Option<&Gait>) -> String {
    let m = graph.model();
    let circ = gait.map(Gait::circulation).unwrap_or_default();
    let mut out =
        String::from("digraph softgait {\n  node [shape=circle, fontname=\"monospace\"];\n");
    for s in m.states() {
        let name = m.format_state(s);
        if graph.contains_state(s) {
            let on = circ.states().binary_search(&s).is_ok();
            let style = if on {
                ", style=bold, color=\"#c0392b\""
            } else {
                ""
            };
            let _ = writeln!(
                out,
                "  \"{name}\" [label=\"{name}\\nN{}\"{style}];",
                s.node_number()
            );
        } else {
            let _ = writeln!(
                out,
                "  \"{name}\" [label=\"{name}\\nN{}\", style=dashed, color=grey, fontcolor=grey];",
                s.node_number()
            );
        }
    }
    let show_all = m.state_count() <= 16;
    for t in graph.transitions() {
        let k = circ.uses(t);
        let (a, b) = (m.format_state(t.from), m.format_state(t.to));
        if k > 0 {
            let r = rewards
                .and_then(|r| r.mean(t))
                .map(|r| format!(" {}", reward_label(r)))
                .unwrap_or_default();
            let _ = writeln!(
                out,
                "  \"{a}\" -> \"{b}\" [label=\"x{k}{r}\", penwidth={}, color=\"#c0392b\", fontcolor=\"#c0392b\"];",
                1.5 + k as f64
            );
        } else if show_all {
            let _ = writeln!(
                out,
                "  \"{a}\" -> \"{b}\" [color=\"#cccccc\", arrowsize=0.5];"
            );
        }
    }
    out.push_str("}\n");
    out
}

/// An SVG of the graph (states on a circle, the gait's arcs bold red with their multiplicity
/// and reward) with the gait's strip of states below it.
pub fn svg(
    graph: &Graph,
    rewards: Option<&Rewards>,
    gait: &Gait,
    stuck: Option<StuckLimb>,
    title: &str,
) -> String {
    let m = graph.model();
    let n = m.state_count();
    let circ = gait.circulation();
    // Room for every state on the circle: about 14 px of circumference per state.
    let size = 640.0f64.max(n as f64 * 14.0);
    let radius = size * 0.38;
    let centre = size / 2.0;
    let node_r = if n <= 16 { 24.0 } else { 12.0 };
    let pos = |s: State| {
        let a = std::f64::consts::TAU * s.index() as f64 / n as f64 - std::f64::consts::FRAC_PI_2;
        (centre + radius * a.cos(), centre + radius * a.sin() + 30.0)
    };
    let strip = strip_svg_body(&m, gait, stuck, 10.0, size + 70.0);
    let width = size.max(strip.0 + 20.0);
    let height = size + 70.0 + strip.1 + 20.0;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width:.0}\" height=\"{height:.0}\" viewBox=\"0 0 {width:.0} {height:.0}\" font-family=\"monospace\">"
    );
    out.push_str(
        "<defs><marker id=\"arrow\" viewBox=\"0 0 10 10\" refX=\"9\" refY=\"5\" markerUnits=\"userSpaceOnUse\" markerWidth=\"8\" markerHeight=\"8\" orient=\"auto-start-reverse\"><path d=\"M0,0 L10,5 L0,10 z\" fill=\"#999\"/></marker>\
<marker id=\"arrow-gait\" viewBox=\"0 0 10 10\" refX=\"9\" refY=\"5\" markerUnits=\"userSpaceOnUse\" markerWidth=\"14\" markerHeight=\"14\" orient=\"auto-start-reverse\"><path d=\"M0,0 L10,5 L0,10 z\" fill=\"#c0392b\"/></marker></defs>\n",
    );
    let _ = writeln!(
        out,
        "<rect width=\"100%\" height=\"100%\" fill=\"white\"/><text x=\"10\" y=\"22\" font-size=\"15\">{}</text>",
        xml_escape(title)
    );
    // An arc is drawn as a slightly bent curve so that a->b and b->a do not overlap.
    let arc_path = |t: Transition| {
        let (x1, y1) = pos(t.from);
        let (x2, y2) = pos(t.to);
        let (dx, dy) = (x2 - x1, y2 - y1);
        let len = (dx * dx + dy * dy).sqrt().max(1e-9);
        let (ux, uy) = (dx / len, dy / len);
        let (sx, sy) = (x1 + ux * node_r, y1 + uy * node_r);
        let (ex, ey) = (x2 - ux * node_r, y2 - uy * node_r);
        let bend = 0.12 * len;
        let (cx, cy) = ((sx + ex) / 2.0 - uy * bend, (sy + ey) / 2.0 + ux * bend);
        // The curve's midpoint, where its label goes.
        let (mx, my) = ((sx + 2.0 * cx + ex) / 4.0, (sy + 2.0 * cy + ey) / 4.0);
        (
            format!("M{sx:.1},{sy:.1} Q{cx:.1},{cy:.1} {ex:.1},{ey:.1}"),
            (mx, my),
        )
    };
    if n <= 16 {
        for t in graph.transitions() {
            if circ.uses(t) == 0 {
                let (d, _) = arc_path(t);
                let _ = writeln!(
                    out,
                    "<path d=\"{d}\" fill=\"none\" stroke=\"#ddd\" stroke-width=\"1\" marker-end=\"url(#arrow)\"/>"
                );
            }
        }
    }
    for (t, k) in circ.iter() {
        let (d, (cx, cy)) = arc_path(t);
        let _ = writeln!(
            out,
            "<path d=\"{d}\" fill=\"none\" stroke=\"#c0392b\" stroke-width=\"{:.1}\" marker-end=\"url(#arrow-gait)\"/>",
            1.5 + k as f64
        );
        let r = rewards
            .and_then(|r| r.mean(t))
            .map(|r| format!(" {}", reward_label(r)))
            .unwrap_or_default();
        let _ = writeln!(
            out,
            "<text x=\"{cx:.1}\" y=\"{cy:.1}\" font-size=\"10\" fill=\"#c0392b\" stroke=\"white\" stroke-width=\"3\" paint-order=\"stroke\" text-anchor=\"middle\">x{k}{}</text>",
            xml_escape(&r)
        );
    }
    let on = circ.states();
    for s in m.states() {
        let (x, y) = pos(s);
        let (fill, stroke, dash) = if !graph.contains_state(s) {
            ("#f4f4f4", "#bbb", " stroke-dasharray=\"4 3\"")
        } else if on.binary_search(&s).is_ok() {
            ("#fdecea", "#c0392b", "")
        } else {
            ("white", "#333", "")
        };
        let _ = writeln!(
            out,
            "<circle cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"{node_r}\" fill=\"{fill}\" stroke=\"{stroke}\" stroke-width=\"1.5\"{dash}/>"
        );
        let fs = if n <= 16 { 12 } else { 7 };
        let _ = writeln!(
            out,
            "<text x=\"{x:.1}\" y=\"{:.1}\" font-size=\"{fs}\" text-anchor=\"middle\">{}</text>",
            y + fs as f64 / 3.0,
            m.format_state(s)
        );
    }
    out.push_str(&strip.2);
    out.push_str("</svg>\n");
    out
}

/// The gait as a strip of states, one picture per state like the paper's figures: each limb a
/// bar, filled when activated (behaviour > 0), red when stuck.
pub fn strip_svg(model: &Model, gait: &Gait, stuck: Option<StuckLimb>) -> String {
    let (w, h, body) = strip_svg_body(model, gait, stuck, 10.0, 10.0);
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{:.0}\" height=\"{:.0}\" font-family=\"monospace\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n{body}</svg>\n",
        w + 20.0,
        h + 20.0
    )
}

/// (width, height, elements) of a strip drawn at (x0, y0), wrapped to fit.
fn strip_svg_body(
    model: &Model,
    gait: &Gait,
    stuck: Option<StuckLimb>,
    x0: f64,
    y0: f64,
) -> (f64, f64, String) {
    let mut out = String::new();
    if gait.is_empty() {
        let _ = writeln!(
            out,
            "<text x=\"{x0}\" y=\"{:.0}\" font-size=\"14\">empty gait: nothing moves</text>",
            y0 + 20.0
        );
        return (240.0, 30.0, out);
    }
    let limbs = model.limbs();
    let bar = 8.0;
    let cell_w = (limbs as f64 * (bar + 4.0) + 12.0).max(40.0);
    let arrow_w = 22.0;
    let cell_h = 46.0;
    // As many states per row as fit in 620 pixels.
    let per_row = ((620.0 / (cell_w + arrow_w)) as usize).max(2);
    let walk = gait.walk();
    let b_max = (model.behaviours() - 1).max(1) as f64;
    let mut max_x = 0.0f64;
    for (i, &s) in walk.iter().enumerate() {
        let row = i / per_row;
        let col = i % per_row;
        let x = x0 + col as f64 * (cell_w + arrow_w);
        let y = y0 + row as f64 * (cell_h + 24.0);
        max_x = max_x.max(x + cell_w + arrow_w);
        let _ = writeln!(
            out,
            "<rect x=\"{x:.1}\" y=\"{y:.1}\" width=\"{cell_w:.1}\" height=\"{cell_h:.1}\" rx=\"6\" fill=\"#fafafa\" stroke=\"#555\"/>"
        );
        for limb in 1..=limbs {
            let v = model.behaviour(s, limb).unwrap_or(0) as f64;
            let bx = x + 6.0 + (limb - 1) as f64 * (bar + 4.0);
            let is_stuck = stuck.is_some_and(|k| k.limb() == limb);
            let colour = if is_stuck { "#c0392b" } else { "#2c3e50" };
            // Relaxed: a hollow bar; activated: filled in proportion to the behaviour.
            let full = 28.0;
            let _ = writeln!(
                out,
                "<rect x=\"{bx:.1}\" y=\"{:.1}\" width=\"{bar}\" height=\"{full}\" fill=\"none\" stroke=\"{colour}\"/>",
                y + 4.0
            );
            if v > 0.0 {
                let h = full * v / b_max;
                let _ = writeln!(
                    out,
                    "<rect x=\"{bx:.1}\" y=\"{:.1}\" width=\"{bar}\" height=\"{h:.1}\" fill=\"{colour}\"/>",
                    y + 4.0 + full - h
                );
            }
        }
        let _ = writeln!(
            out,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\" text-anchor=\"middle\">{}</text>",
            x + cell_w / 2.0,
            y + cell_h - 4.0,
            model.format_state(s)
        );
        if i + 1 < walk.len() {
            let ax = x + cell_w + 3.0;
            let ay = y + cell_h / 2.0;
            let _ = writeln!(
                out,
                "<path d=\"M{ax:.1},{ay:.1} h{:.1} m-5,-4 l5,4 l-5,4\" fill=\"none\" stroke=\"#555\" stroke-width=\"1.5\"/>",
                arrow_w - 6.0
            );
        }
    }
    let rows = walk.len().div_ceil(per_row);
    (max_x - x0, rows as f64 * (cell_h + 24.0), out)
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// The circulation's arcs with multiplicity and reward, one per line, for text output.
pub fn arc_table(model: &Model, circ: &Circulation, rewards: Option<&Rewards>) -> String {
    let mut out = String::new();
    for (t, k) in circ.iter() {
        let r = rewards
            .and_then(|r| r.mean(t))
            .map(reward_label)
            .unwrap_or_default();
        let _ = writeln!(
            out,
            "{}->{} x{k} {r}",
            model.format_state(t.from),
            model.format_state(t.to)
        );
    }
    out
}

/// A picture of a route: the table, its obstacles (and the corridor, when following a path), the
/// planned path coloured by segment with a legend of its gaits, the walked path when given, and
/// the start and goal. Coordinates in the map's unit, y up.
pub fn route_svg(
    map: &crate::route::Map,
    planned: &crate::route::Route,
    walked: Option<&[crate::motion::Pose2]>,
    goal: Option<crate::route::Goal>,
) -> String {
    const COLORS: [&str; 6] = [
        "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf",
    ];
    let [x0, y0, x1, y1] = map.bounds;
    let (w, h) = (x1 - x0, y1 - y0);
    let scale = 800.0 / w.max(h);
    let legend_h = 22.0 * (planned.segments.len().min(12) as f64 + 1.0);
    let (pw, ph) = (w * scale + 20.0, h * scale + 20.0 + legend_h);
    let px = |x: f64| 10.0 + (x - x0) * scale;
    let py = |y: f64| 10.0 + (y1 - y) * scale;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{pw:.0}" height="{ph:.0}" font-family="sans-serif" font-size="13">"#
    );
    let _ = writeln!(
        s,
        r##"<rect x="10" y="10" width="{:.1}" height="{:.1}" fill="#fafaf5" stroke="#333"/>"##,
        w * scale,
        h * scale
    );
    for c in &map.circles {
        let _ = writeln!(
            s,
            r##"<circle cx="{:.1}" cy="{:.1}" r="{:.1}" fill="#999"/>"##,
            px(c.center[0]),
            py(c.center[1]),
            c.radius * scale
        );
    }
    for p in &map.polygons {
        let pts: Vec<String> = p
            .points
            .iter()
            .map(|q| format!("{:.1},{:.1}", px(q[0]), py(q[1])))
            .collect();
        let _ = writeln!(s, r##"<polygon points="{}" fill="#999"/>"##, pts.join(" "));
    }
    if let Some(c) = &map.corridor {
        let pts: Vec<String> = c
            .points
            .iter()
            .map(|q| format!("{:.1},{:.1}", px(q[0]), py(q[1])))
            .collect();
        let _ = writeln!(
            s,
            r##"<polyline points="{}" fill="none" stroke="#e8e0c8" stroke-width="{:.1}" stroke-linejoin="round" stroke-linecap="round"/>"##,
            pts.join(" "),
            2.0 * c.half_width * scale
        );
    }
    // One colour per gait, in the order the route first uses them; transits grey.
    let mut names: Vec<&str> = Vec::new();
    for seg in &planned.segments {
        if seg.gait != "transit" && !names.contains(&seg.gait.as_str()) {
            names.push(&seg.gait);
        }
    }
    let color_of = |g: &str| {
        names
            .iter()
            .position(|n| *n == g)
            .map_or("#777", |i| COLORS[i % COLORS.len()])
    };
    // The planned path, segment by segment (each segment's poses follow on from the last's).
    let mut k = 0usize;
    for seg in &planned.segments {
        let n = seg.walk.len().saturating_sub(1);
        let end = (k + n).min(planned.poses.len().saturating_sub(1));
        let pts: Vec<String> = planned.poses[k..=end]
            .iter()
            .map(|p| format!("{:.1},{:.1}", px(p.x), py(p.y)))
            .collect();
        let color = color_of(&seg.gait);
        let _ = writeln!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{color}" stroke-width="2.5"/>"#,
            pts.join(" ")
        );
        k = end;
    }
    if let Some(walked) = walked {
        let pts: Vec<String> = walked
            .iter()
            .map(|p| format!("{:.1},{:.1}", px(p.x), py(p.y)))
            .collect();
        let _ = writeln!(
            s,
            r##"<polyline points="{}" fill="none" stroke="#000" stroke-width="1.5" stroke-dasharray="5,3"/>"##,
            pts.join(" ")
        );
    }
    let r = (map.robot_radius * scale).max(3.0);
    if let Some(p) = planned.poses.first() {
        let _ = writeln!(
            s,
            r##"<circle cx="{:.1}" cy="{:.1}" r="{r:.1}" fill="none" stroke="#2ca02c" stroke-width="2"/>"##,
            px(p.x),
            py(p.y)
        );
    }
    if let Some(g) = goal {
        let _ = writeln!(
            s,
            r##"<circle cx="{:.1}" cy="{:.1}" r="{:.1}" fill="none" stroke="#d62728" stroke-width="2" stroke-dasharray="4,2"/>"##,
            px(g.x),
            py(g.y),
            (g.tolerance * scale).max(3.0)
        );
    }
    let mut y = h * scale + 34.0;
    let _ = writeln!(
        s,
        r#"<text x="10" y="{y:.0}">{} transitions, {:.1} s{}; dashed: walked</text>"#,
        planned.transitions(),
        planned.time_s,
        if planned.optimal {
            ", optimal on its lattice"
        } else {
            ""
        }
    );
    for seg in planned.segments.iter().take(11) {
        y += 22.0;
        let color = color_of(&seg.gait);
        let _ = writeln!(
            s,
            r#"<line x1="10" y1="{:.0}" x2="40" y2="{:.0}" stroke="{color}" stroke-width="3"/><text x="48" y="{y:.0}">{} x{} ({} transitions)</text>"#,
            y - 4.0,
            y - 4.0,
            xml_escape(&seg.gait),
            seg.periods,
            seg.walk.len().saturating_sub(1)
        );
    }
    s.push_str("</svg>\n");
    s
}

#[cfg(all(test, feature = "csv"))]
mod tests {
    use super::*;

    fn setup() -> (Model, Graph, Rewards, Gait) {
        let r = Rewards::from_csv_inferred(include_str!("../../examples/paper-rewards.csv"), 2)
            .unwrap();
        let m = r.model();
        let g = Graph::complete(m);
        let w = ["000", "111", "100", "000"]
            .iter()
            .map(|s| m.parse_state(s).unwrap())
            .collect();
        let gait = Gait::from_walk(w, &g).unwrap();
        (m, g, r, gait)
    }

    #[test]
    fn dot_highlights_the_gait() {
        let (_, g, r, gait) = setup();
        let d = dot(&g, Some(&r), Some(&gait));
        assert!(d.starts_with("digraph"));
        assert!(d.contains("\"000\" -> \"111\" [label=\"x1 (1, 0.5, 0)\""));
        assert_eq!(d.matches(" -> ").count(), 56);
        assert_eq!(d.matches("penwidth").count(), 3);
    }

    #[test]
    fn svg_has_every_state_and_the_strip() {
        let (m, g, r, gait) = setup();
        let stuck = m.stuck_limb(2, 0).unwrap();
        let g = g.with_stuck_limb(stuck);
        let s = svg(&g, Some(&r), &Gait::empty(), Some(stuck), "t<1>");
        assert!(s.contains("empty gait"));
        assert!(s.contains("t&lt;1&gt;"));
        assert_eq!(s.matches("<circle").count(), 8);
        assert_eq!(s.matches("stroke-dasharray").count(), 4);
        let (_, g, r, _) = setup();
        let s = svg(&g, Some(&r), &gait, None, "paper");
        assert_eq!(s.matches("url(#arrow-gait)\"/>").count(), 3);
        assert_eq!(strip_text(&m, &gait), "000 -> 111 -> 100 -> 000");
        let strip = strip_svg(&m, &gait, None);
        assert_eq!(strip.matches("rx=\"6\"").count(), 4);
    }
}
