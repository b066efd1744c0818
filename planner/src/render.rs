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
    // An arc is drawn as a slightly bent curve so that a->b and b->a do not overlap: a quadratic
    // Bezier from the edge of one state's circle to the other's.
    let arc_curve = |t: Transition| {
        let (x1, y1) = pos(t.from);
        let (x2, y2) = pos(t.to);
        let (dx, dy) = (x2 - x1, y2 - y1);
        let len = (dx * dx + dy * dy).sqrt().max(1e-9);
        let (ux, uy) = (dx / len, dy / len);
        let (sx, sy) = (x1 + ux * node_r, y1 + uy * node_r);
        let (ex, ey) = (x2 - ux * node_r, y2 - uy * node_r);
        let bend = 0.12 * len;
        let (cx, cy) = ((sx + ex) / 2.0 - uy * bend, (sy + ey) / 2.0 + ux * bend);
        [(sx, sy), (cx, cy), (ex, ey)]
    };
    let path_d = |c: Curve| {
        let [(sx, sy), (cx, cy), (ex, ey)] = c;
        format!("M{sx:.1},{sy:.1} Q{cx:.1},{cy:.1} {ex:.1},{ey:.1}")
    };
    if n <= 16 {
        for t in graph.transitions() {
            if circ.uses(t) == 0 {
                let d = path_d(arc_curve(t));
                let _ = writeln!(
                    out,
                    "<path d=\"{d}\" fill=\"none\" stroke=\"#ddd\" stroke-width=\"1\" marker-end=\"url(#arrow)\"/>"
                );
            }
        }
    }
    let arcs: Vec<(u32, Curve, String)> = circ
        .iter()
        .map(|(t, k)| {
            let r = rewards
                .and_then(|r| r.mean(t))
                .map(|r| format!(" {}", reward_label(r)))
                .unwrap_or_default();
            (k, arc_curve(t), format!("x{k}{r}"))
        })
        .collect();
    for (k, c, _) in &arcs {
        let _ = writeln!(
            out,
            "<path d=\"{}\" fill=\"none\" stroke=\"#c0392b\" stroke-width=\"{:.1}\" marker-end=\"url(#arrow-gait)\"/>",
            path_d(*c),
            1.5 + f64::from(*k)
        );
    }
    // The labels go on top of every arc, each where it covers no other label, no state and
    // as little of the gait's arcs as can be: two arcs between the same states, or arcs crossing
    // near the middle, would otherwise put their labels on one another. A label with no clear
    // spot near its arc goes to a column right of the graph, with a leader. Above
    // MAX_LABELLED_ARCS (an exploring circuit) labels would hide the picture: left out, said.
    let nodes: Vec<(f64, f64)> = m.states().map(pos).collect();
    let curves: Vec<Curve> = arcs.iter().map(|a| a.1).collect();
    let samples: Vec<(f64, f64)> = curves
        .iter()
        .flat_map(|&c| (0..=24).map(move |i| bezier(c, f64::from(i) / 24.0)))
        .collect();
    let canvas = LabelBox {
        x0: 0.0,
        y0: 30.0,
        x1: size,
        y1: size + 60.0,
    };
    let mut placed: Vec<LabelBox> = Vec::new();
    let mut texts = String::new();
    let mut column_y = 50.0;
    let mut column_w: f64 = 0.0;
    let labelled = arcs.len() <= MAX_LABELLED_ARCS;
    for (_, c, text) in arcs.iter().filter(|_| labelled) {
        let spot =
            place_label(text, *c, &samples, &nodes, node_r, &placed, canvas).unwrap_or_else(|| {
                // The column: every label there is below the one before, so none overlap.
                let w = LabelBox::of_text(text, 0.0, 0.0).x1 * 2.0;
                column_w = column_w.max(w);
                let (x, y) = (size + 10.0 + w / 2.0, column_y);
                column_y += 1.4 * LABEL_FONT;
                LabelSpot {
                    along: 0.5,
                    offset: f64::INFINITY,
                    anchor: (size + 10.0, y - 0.3 * LABEL_FONT),
                    text_x: x,
                    text_y: y,
                    bounds: LabelBox::of_text(text, x, y),
                }
            });
        let (ax, ay) = bezier(*c, spot.along);
        if spot.offset > 0.0 {
            // Moved off its arc: a thin leader says whose label it is (drawn before every
            // label, so that no leader crosses another's text).
            let _ = writeln!(
                out,
                "<line x1=\"{ax:.1}\" y1=\"{ay:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"#c0392b\" stroke-width=\"0.6\" stroke-opacity=\"0.7\"/>",
                spot.anchor.0, spot.anchor.1
            );
        }
        let _ = writeln!(
            texts,
            "<text x=\"{:.1}\" y=\"{:.1}\" font-size=\"{LABEL_FONT}\" fill=\"#c0392b\" stroke=\"white\" stroke-width=\"3\" paint-order=\"stroke\" text-anchor=\"middle\">{}</text>",
            spot.text_x,
            spot.text_y,
            xml_escape(text)
        );
        placed.push(spot.bounds);
    }
    if !labelled {
        let _ = writeln!(
            texts,
            "<text x=\"10\" y=\"40\" font-size=\"11\" fill=\"#555\">{} arcs: their labels are left out (softgait rewards lists each)</text>",
            arcs.len()
        );
    }
    out.push_str(&texts);
    let width = if column_w > 0.0 {
        width.max(size + 20.0 + column_w)
    } else {
        width
    };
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
    let mut head = String::new();
    let _ = writeln!(
        head,
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{width:.0}\" height=\"{height:.0}\" viewBox=\"0 0 {width:.0} {height:.0}\" font-family=\"monospace\">"
    );
    head.push_str(
        "<defs><marker id=\"arrow\" viewBox=\"0 0 10 10\" refX=\"9\" refY=\"5\" markerUnits=\"userSpaceOnUse\" markerWidth=\"8\" markerHeight=\"8\" orient=\"auto-start-reverse\"><path d=\"M0,0 L10,5 L0,10 z\" fill=\"#999\"/></marker>\
<marker id=\"arrow-gait\" viewBox=\"0 0 10 10\" refX=\"9\" refY=\"5\" markerUnits=\"userSpaceOnUse\" markerWidth=\"14\" markerHeight=\"14\" orient=\"auto-start-reverse\"><path d=\"M0,0 L10,5 L0,10 z\" fill=\"#c0392b\"/></marker></defs>\n",
    );
    let _ = writeln!(
        head,
        "<rect width=\"100%\" height=\"100%\" fill=\"white\"/><text x=\"10\" y=\"22\" font-size=\"15\">{}</text>",
        xml_escape(title)
    );
    head + &out
}

/// A gait arc as drawn: a quadratic Bezier curve's start, control point and end.
type Curve = [(f64, f64); 3];

/// More gait arcs than this (an exploring circuit covers every arc) get no labels: they would
/// hide the picture, and placing them costs the supervisor's thread, which renders the SVG.
const MAX_LABELLED_ARCS: usize = 32;

/// The gait arcs' label font (px, monospace: every character is 0.6 em wide).
const LABEL_FONT: f64 = 10.0;

/// An axis-aligned box in the picture's pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LabelBox {
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
}

impl LabelBox {
    /// The box of `text` drawn centred on x with its baseline at y.
    fn of_text(text: &str, x: f64, y: f64) -> LabelBox {
        // 0.6 em a character, and the white halo (stroke-width 3) around it.
        let w = text.chars().count() as f64 * 0.6 * LABEL_FONT + 3.0;
        LabelBox {
            x0: x - w / 2.0,
            y0: y - 0.8 * LABEL_FONT - 1.5,
            x1: x + w / 2.0,
            y1: y + 0.25 * LABEL_FONT + 1.5,
        }
    }

    fn overlap(&self, o: &LabelBox) -> f64 {
        let w = (self.x1.min(o.x1) - self.x0.max(o.x0)).max(0.0);
        let h = (self.y1.min(o.y1) - self.y0.max(o.y0)).max(0.0);
        w * h
    }

    fn area(&self) -> f64 {
        (self.x1 - self.x0) * (self.y1 - self.y0)
    }

    fn contains(&self, (x, y): (f64, f64)) -> bool {
        (self.x0..=self.x1).contains(&x) && (self.y0..=self.y1).contains(&y)
    }

    /// Overlap with a circle, as the overlap with the square around it.
    fn overlap_circle(&self, (x, y): (f64, f64), r: f64) -> f64 {
        self.overlap(&LabelBox {
            x0: x - r,
            y0: y - r,
            x1: x + r,
            y1: y + r,
        })
    }
}

/// The point at parameter `t` of a quadratic Bezier curve.
fn bezier([(sx, sy), (cx, cy), (ex, ey)]: Curve, t: f64) -> (f64, f64) {
    let u = 1.0 - t;
    (
        u * u * sx + 2.0 * u * t * cx + t * t * ex,
        u * u * sy + 2.0 * u * t * cy + t * t * ey,
    )
}

/// Where one label goes: the point of its arc it belongs to (`along`), how far off the arc it
/// was moved, the text's anchor and its box.
struct LabelSpot {
    along: f64,
    offset: f64,
    anchor: (f64, f64),
    text_x: f64,
    text_y: f64,
    bounds: LabelBox,
}

/// The best spot near its arc where `text` covers no placed label, no state and stays on the
/// canvas: the first (nearest the arc's middle) that covers no point of the gait's arcs
/// (`samples`), else the clear one covering fewest. None when no spot is clear.
fn place_label(
    text: &str,
    curve: Curve,
    samples: &[(f64, f64)],
    nodes: &[(f64, f64)],
    node_r: f64,
    placed: &[LabelBox],
    canvas: LabelBox,
) -> Option<LabelSpot> {
    let [(sx, sy), _, (ex, ey)] = curve;
    let len = ((ex - sx).powi(2) + (ey - sy).powi(2)).sqrt().max(1e-9);
    // Perpendicular to the chord, on the side the arc bends to first (away from its twin).
    let (nx, ny) = (-(ey - sy) / len, (ex - sx) / len);
    let mut best: Option<(f64, LabelSpot)> = None;
    for offset in [0.0, 9.0, 18.0, 28.0, 40.0, 55.0, 75.0, 100.0, 130.0, 170.0] {
        for along in [0.5, 0.4, 0.6, 0.3, 0.7, 0.22, 0.78, 0.15, 0.85] {
            let (ax, ay) = bezier(curve, along);
            for side in [-1.0, 1.0] {
                if offset == 0.0 && side > 0.0 {
                    continue;
                }
                let (tx, ty) = (ax + side * nx * offset, ay + side * ny * offset);
                // Centre the box on the spot: the baseline sits below the middle.
                let text_y = ty + 0.3 * LABEL_FONT;
                let bounds = LabelBox::of_text(text, tx, text_y);
                let clear = bounds.overlap(&canvas) >= bounds.area() - 1e-9
                    && placed.iter().all(|b| b.overlap(&bounds) == 0.0)
                    && nodes
                        .iter()
                        .all(|&p| bounds.overlap_circle(p, node_r + 2.0) == 0.0);
                if !clear {
                    continue;
                }
                let covered = samples.iter().filter(|&&p| bounds.contains(p)).count();
                let spot = LabelSpot {
                    along,
                    offset,
                    anchor: (tx, ty),
                    text_x: tx,
                    text_y,
                    bounds,
                };
                if covered == 0 {
                    return Some(spot);
                }
                let cost = covered as f64 * 50.0 + offset + 20.0 * (along - 0.5).abs();
                if best.as_ref().is_none_or(|(c, _)| cost < *c) {
                    best = Some((cost, spot));
                }
            }
        }
    }
    best.map(|(_, s)| s)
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

    /// The gait labels as drawn (`<text ... fill="#c0392b">`): their boxes, from the SVG.
    fn label_boxes(svg: &str) -> Vec<(LabelBox, String)> {
        let attr = |tag: &str, name: &str| -> f64 {
            let at = tag.find(&format!(" {name}=\"")).unwrap() + name.len() + 3;
            tag[at..at + tag[at..].find('"').unwrap()].parse().unwrap()
        };
        svg.lines()
            .filter(|l| l.starts_with("<text") && l.contains("fill=\"#c0392b\""))
            .map(|l| {
                let text = &l[l.find('>').unwrap() + 1..l.rfind("</text>").unwrap()];
                let b = LabelBox::of_text(text, attr(l, "x"), attr(l, "y"));
                (b, text.to_string())
            })
            .collect()
    }

    /// Every gait label clear of every other and of every state's circle, and on the picture.
    fn assert_labels_clear(svg: &str, arcs: usize) {
        let labels = label_boxes(svg);
        assert_eq!(labels.len(), arcs, "one label per gait arc");
        let circles: Vec<(f64, f64, f64)> = svg
            .lines()
            .filter(|l| l.starts_with("<circle"))
            .map(|l| {
                let get = |n: &str| -> f64 {
                    let at = l.find(&format!(" {n}=\"")).unwrap() + n.len() + 3;
                    l[at..at + l[at..].find('"').unwrap()].parse().unwrap()
                };
                (get("cx"), get("cy"), get("r"))
            })
            .collect();
        let width: f64 = {
            let at = svg.find(" width=\"").unwrap() + 8;
            svg[at..at + svg[at..].find('"').unwrap()].parse().unwrap()
        };
        for (i, (a, ta)) in labels.iter().enumerate() {
            assert!(
                a.x0 >= 0.0 && a.y0 >= 0.0 && a.x1 <= width,
                "{ta} off the picture: {a:?}"
            );
            for (b, tb) in &labels[i + 1..] {
                assert!(a.overlap(b) == 0.0, "{ta:?} {a:?} covers {tb:?} {b:?}");
            }
            for &(x, y, r) in &circles {
                // The nearest point of the box to the centre is outside the circle.
                let nx = x.clamp(a.x0, a.x1) - x;
                let ny = y.clamp(a.y0, a.y1) - y;
                assert!(
                    nx * nx + ny * ny > r * r,
                    "{ta:?} {a:?} covers the state at ({x}, {y})"
                );
            }
        }
    }

    #[test]
    fn the_papers_gaits_have_labels_that_do_not_overlap() {
        let (m, g, r, _) = setup();
        let failed = g.clone().with_stuck_limb(m.stuck_limb(2, 0).unwrap());
        for graph in [&g, &failed] {
            for objective in crate::Objective::ALL {
                let req = crate::optimize::PlanRequest::paper(objective);
                let p = crate::optimize::plan(graph, &r, &req).unwrap();
                let s = svg(graph, Some(&r), &p.gait, None, "paper");
                assert_labels_clear(&s, p.gait.circulation().iter().count());
            }
        }
    }

    /// A closed walk through `steps` (state indices, consecutive repeats dropped) from state 0
    /// on `limbs` limbs, with continuous rewards of up to +-100 from `seed`: its labels clear.
    fn check_random_walk(limbs: usize, steps: &[usize], seed: u64) -> String {
        let m = Model::sma(limbs).unwrap();
        let n = m.state_count();
        let states: Vec<State> = m.states().collect();
        let mut walk = vec![states[0]];
        for &k in steps {
            let next = states[k % n];
            if next != *walk.last().unwrap() {
                walk.push(next);
            }
        }
        if *walk.last().unwrap() != states[0] {
            walk.push(states[0]);
        }
        let g = Graph::complete(m);
        let gait = Gait::from_walk(walk, &g).unwrap();
        let mut csv = String::from("from,to,dx,dy,dtheta\n");
        let mut x = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let mut next = || {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((x >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 200.0
        };
        for t in g.transitions() {
            let _ = writeln!(
                csv,
                "{},{},{:.2},{:.2},{:.1}",
                m.format_state(t.from),
                m.format_state(t.to),
                next(),
                next(),
                next()
            );
        }
        let r = Rewards::from_csv_inferred(&csv, 2).unwrap();
        let s = svg(&g, Some(&r), &gait, None, "random");
        assert_labels_clear(&s, gait.circulation().iter().count());
        s
    }

    #[test]
    fn labels_with_no_clear_spot_by_their_arc_go_to_the_column() {
        // Found by the property test: spots by the arcs alone left two labels overlapping.
        let _ = check_random_walk(4, &[4, 11, 12, 13, 11, 13], 46);
        // Found by searching walks: 15 arcs with one label that has no clear spot by its arc.
        let steps = [12, 1, 5, 13, 11, 12, 9, 6, 12, 13, 10, 12, 12, 1, 12];
        let s = check_random_walk(4, &steps, 119);
        let column = label_boxes(&s).iter().filter(|(b, _)| b.x0 > 640.0).count();
        assert!(column > 0, "no label in the column");
    }

    #[test]
    fn an_exploring_circuit_is_drawn_without_labels_and_says_so() {
        // Every arc: i -> j -> i for each pair, from 0 back to 0.
        let (m, g, r, _) = setup();
        let states: Vec<State> = m.states().collect();
        let mut walk = vec![states[0]];
        for i in 0..8 {
            if *walk.last().unwrap() != states[i] {
                walk.push(states[i]);
            }
            for j in i + 1..8 {
                walk.extend([states[j], states[i]]);
            }
        }
        if *walk.last().unwrap() != states[0] {
            walk.push(states[0]);
        }
        let gait = Gait::from_walk(walk, &g).unwrap();
        assert_eq!(gait.circulation().iter().count(), 56);
        let s = svg(&g, Some(&r), &gait, None, "exploring");
        assert_labels_clear(&s, 0);
        assert!(
            s.contains("56 arcs: their labels are left out"),
            "{}",
            &s[..400]
        );
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]
        /// Any closed walk of up to 15 transitions on 3 or 4 limbs, with rewards of any size
        /// (their labels up to 30 characters): the labels never overlap.
        #[test]
        fn labels_never_overlap(
            limbs in 3usize..=4,
            steps in proptest::collection::vec(0usize..16, 2..15),
            seed in 0u64..1000,
        ) {
            let _ = check_random_walk(limbs, &steps, seed);
        }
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
