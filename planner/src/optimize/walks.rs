//! The dedicated exact search ([`Formulation::Search`]): the best closed walk of at most l_max
//! transitions with side bounds, by branch and bound over walks with Lagrangian bounds.
//!
//! A gait is a closed walk, so it is connected by construction: no connectivity branching. Every
//! closed walk is searched once from its lowest state s, over states >= s only. For one start s
//! and multipliers lambda on the side bounds (J^y, J^theta, the task's own component when it is
//! bounded, t(L)), dynamic programming over (state, transitions left) gives the best
//! lambda-weighted completion back to s: f(a) - sum_i lambda_i g_i(a) per arc, where f is the
//! task's component (signed) and g_i the bounded quantities. Any feasible walk W satisfies
//! f(W) <= f(W) - lambda.g(W) + sum_i h_i(lambda_i) (h_i = lambda_i hi_i for lambda_i > 0,
//! lambda_i lo_i for lambda_i < 0), so prefix + best completion + h bounds every walk through a
//! node of the search, and the length bound is exact in the DP. The multipliers come from
//! cutting planes on the start's Lagrangian dual (each table's best walk is a cut; a small LP
//! gives the next multipliers); the search keeps the best few multipliers' tables and takes the
//! smallest bound at each node, plus per-quantity reachability (the most and least of g_i any
//! completion adds) and the return to s within the transitions left. The first start's
//! multipliers bound the others, which are searched best bound first; within a start, passes
//! with a floor under its bound find a good incumbent before the full proof.
//!
//! Among walks worth the same (within half the rewards' common step, or float noise without
//! one), the shorter wins, as in the ILP's tie-break: a node that can only tie is explored only
//! while a completion that keeps it shorter than the incumbent (the table at that many
//! transitions left) can reach the incumbent's value. Exact: the ILP (flow
//! formulation with connectivity branching) is the cross-check in the property tests.

// Tables are indexed [transitions left * n + state]; index loops read clearest here.
#![allow(clippy::needless_range_loop)]

use super::arcs::*;
use super::request::*;
use std::time::Instant;

/// Walks longer than this are left to the ILP: the tables grow with l_max and the walks' count
/// with it, while the flow ILP's size does not depend on l_max.
pub(crate) const SEARCH_MAX_LEN: u32 = 100;

/// Cutting-plane iterations per start, and multiplier tables kept for the node bounds.
const DUAL_ITERATIONS: usize = 30;
/// The first pass's floor below a start's bound (relative to it), and its growth per pass.
const FLOOR_FIRST: f64 = 0.01;
const FLOOR_GROWTH: f64 = 2.0;

/// The multipliers' box in the cutting-plane LP: |lambda_i| <= LAMBDA_CAP max|f| / max|g_i|.
const LAMBDA_CAP: f64 = 20.0;
const KEPT_TABLES: usize = 4;
/// At most this many tables per start: the kept ones and two per side around the best.
const MAX_TABLES: usize = KEPT_TABLES + 2 * 4;

/// The outcome, in user space like the ILP search's.
pub(crate) struct WalkFound {
    pub(crate) flows: Option<Vec<u32>>,
    pub(crate) optimal: bool,
    pub(crate) bound: Option<f64>,
    pub(crate) nodes: usize,
    pub(crate) duals: usize,
}

/// One bounded quantity: g(a) per arc within [lo, hi] (either end may be infinite).
struct Side {
    g: Vec<f64>,
    lo: f64,
    hi: f64,
    tol: f64,
}

/// A table of best completions for one weight vector: value[r * n + v] is the best weight of a
/// walk from v back to the start with at most r transitions (-inf when none).
struct Table {
    value: Vec<f64>,
}

/// max_u (row[u] + prev[u]), in four lanes (the compiler keeps them in vector registers).
#[inline]
fn max_plus(row: &[f64], prev: &[f64]) -> f64 {
    let mut acc = [f64::NEG_INFINITY; 4];
    let (rc, pc) = (row.chunks_exact(4), prev.chunks_exact(4));
    let (rr, pr) = (rc.remainder(), pc.remainder());
    for (r, p) in rc.zip(pc) {
        for j in 0..4 {
            let x = r[j] + p[j];
            acc[j] = if x > acc[j] { x } else { acc[j] };
        }
    }
    let mut best = acc[0].max(acc[1]).max(acc[2].max(acc[3]));
    for (r, p) in rr.iter().zip(pr) {
        let x = r + p;
        if x > best {
            best = x;
        }
    }
    best
}

/// A start's table at some multipliers, with its best walk's cutting plane.
struct Seed {
    dual: Dual,
    cut: (f64, Vec<f64>),
}

struct Dual {
    lambda: Vec<f64>,
    /// The arcs' weights f - lambda.g.
    w: Vec<f64>,
    h: f64,
    table: Table,
    /// The start's dual value with these multipliers: a bound on every walk from it.
    phi: f64,
    /// The same bound on the walks of at most r transitions, r = 0..=l.
    by_len: Vec<f64>,
}

pub(crate) struct WalkSearch<'a> {
    arcs: &'a Arcs,
    req: &'a PlanRequest,
    deadline: Instant,
    n: usize,
    l: usize,
    /// The task's component per arc, signed so that higher is better.
    f: Vec<f64>,
    sides: Vec<Side>,
    /// Arcs out of each state, sorted by their head.
    out: Vec<Vec<usize>>,
    /// A walk must beat the incumbent by more than this to count as better.
    improve: f64,
    step: Option<f64>,
    ties: bool,
    // The incumbent: score, length, arcs of the walk.
    best: Option<(f64, usize, Vec<usize>)>,
    nodes: usize,
    duals: usize,
    timed_out: bool,
    /// The quanta of f and of each g_i for the memo's keys.
    quanta: Vec<f64>,
    memo: Memo,
    /// A pass's own floor: nodes bounded at or below it are pruned too (see `search_from`).
    floor: f64,
}

impl<'a> WalkSearch<'a> {
    /// The search for walks of at most `longest` transitions (the budgets' longest gait).
    pub(crate) fn new(
        arcs: &'a Arcs,
        req: &'a PlanRequest,
        longest: u32,
        deadline: Instant,
    ) -> Self {
        let n = arcs.states.len();
        let na = arcs.list.len();
        let comp = req.objective.component();
        let sign = if req.objective.maximise() { 1.0 } else { -1.0 };
        let f: Vec<f64> = arcs.reward.iter().map(|r| sign * r.get(comp)).collect();
        let mut sides = Vec::new();
        for c in crate::rewards::Component::ALL {
            let b = req.bounds.get(c);
            if b.lo.is_finite() || b.hi.is_finite() {
                let scale = |v: f64| if v.is_finite() { v.abs().max(1.0) } else { 1.0 };
                sides.push(Side {
                    g: arcs.reward.iter().map(|r| r.get(c)).collect(),
                    lo: b.lo,
                    hi: b.hi,
                    tol: 1e-9 * scale(b.lo).max(scale(b.hi)),
                });
            }
        }
        if let Some(tb) = &req.time_budget {
            sides.push(Side {
                g: arcs.time.clone(),
                lo: f64::NEG_INFINITY,
                hi: tb.t_max,
                tol: TOLERANCE,
            });
        }
        let mut out = vec![Vec::new(); n];
        for a in 0..na {
            out[arcs.ends[a].0].push(a);
        }
        for o in &mut out {
            o.sort_by_key(|&a| arcs.ends[a].1);
        }
        let step = resolution_of(arcs.reward.iter().map(|r| r.get(comp)));
        let l = longest.max(1) as usize;
        let quantum =
            |v: &[f64]| 1e-9 * (v.iter().fold(0.0, |m: f64, x| m.max(x.abs())) * l as f64).max(1.0);
        let mut quanta = vec![quantum(&f)];
        quanta.extend(sides.iter().map(|s| quantum(&s.g)));
        WalkSearch {
            arcs,
            req,
            deadline,
            n,
            l,
            f,
            sides,
            out,
            improve: step.map_or(0.0, |q| q / 2.0),
            step,
            ties: req.shortest_among_ties,
            best: None,
            nodes: 0,
            duals: 0,
            timed_out: false,
            quanta,
            memo: Memo::default(),
            floor: f64::NEG_INFINITY,
        }
    }

    fn margin(&self, v: f64) -> f64 {
        match self.step {
            Some(_) => self.improve,
            None => 1e-9 * v.abs().max(1.0),
        }
    }

    /// Whether a walk worth `v` with `len` transitions beats the incumbent.
    fn better(&self, v: f64, len: usize) -> bool {
        match &self.best {
            None => true,
            Some((bv, bl, _)) => {
                let m = self.margin(*bv);
                v > bv + m || (self.ties && v >= bv - m && len < *bl)
            }
        }
    }

    /// The least bound a node needs to hold anything better: it may tie the incumbent only
    /// while its shortest completion is shorter.
    fn threshold(&self, min_len: usize) -> f64 {
        match &self.best {
            None => f64::NEG_INFINITY,
            Some((bv, bl, _)) => {
                let m = self.margin(*bv);
                if self.ties && min_len < *bl {
                    bv - m
                } else {
                    bv + m
                }
            }
        }
    }

    /// The transitions a completion may add after a child at depth k + 1 and still leave the
    /// walk shorter than the incumbent (0 when it cannot; then `hopeless` ignores it).
    fn short_left(&self, k: usize) -> usize {
        match &self.best {
            Some((_, bl, _)) if self.ties => bl.saturating_sub(k + 2),
            _ => 0,
        }
    }

    /// Whether a node whose shortest closed walk has `min_len` transitions holds nothing
    /// better than the incumbent nor a shorter tie: `full` bounds every completion of it,
    /// `short` those with fewer transitions in all than the incumbent; the pass's floor too.
    fn hopeless(&self, full: f64, short: f64, min_len: usize) -> bool {
        match &self.best {
            None => full <= self.floor,
            Some((bv, bl, _)) => {
                let m = self.margin(*bv);
                full <= (bv + m).max(self.floor)
                    && (!self.ties || min_len >= *bl || short <= (bv - m).max(self.floor))
            }
        }
    }

    fn offer(&mut self, walk: &[usize]) {
        let v: f64 = walk.iter().map(|&a| self.f[a]).sum();
        if !self.sides.iter().all(|s| {
            let g: f64 = walk.iter().map(|&a| s.g[a]).sum();
            g >= s.lo - s.tol && g <= s.hi + s.tol
        }) {
            return;
        }
        if self.better(v, walk.len()) {
            self.best = Some((v, walk.len(), walk.to_vec()));
        }
    }

    /// Best completions back to `s` over states >= s for arc weights `w`: a max-plus product
    /// per transition left, over the weights as a dense matrix (-inf where no arc).
    fn table(&self, s: usize, w: &[f64]) -> Table {
        let (n, l) = (self.n, self.l);
        let mut dense = vec![f64::NEG_INFINITY; n * n];
        for (a, &(from, to)) in self.arcs.ends.iter().enumerate() {
            dense[from * n + to] = w[a];
        }
        let mut value = vec![f64::NEG_INFINITY; (l + 1) * n];
        value[s] = 0.0;
        for r in 1..=l {
            let (done, rest) = value.split_at_mut(r * n);
            let prev = &done[(r - 1) * n..];
            let cur = &mut rest[..n];
            for v in s..n {
                let x = max_plus(&dense[v * n + s..(v + 1) * n], &prev[s..]);
                cur[v] = if x > prev[v] { x } else { prev[v] };
            }
        }
        Table { value }
    }

    /// The arc out of u (to a state >= s) that the table's best walk of at most r transitions
    /// takes first, or None when that walk has fewer than r (the DP's own choice, recomputed).
    fn choice(&self, s: usize, t: &Table, w: &[f64], u: usize, r: usize) -> Option<usize> {
        let n = self.n;
        let prev = &t.value[(r - 1) * n..r * n];
        let (mut best, mut arg) = (prev[u], None);
        for &a in &self.out[u] {
            let v = self.arcs.ends[a].1;
            if v >= s {
                let x = w[a] + prev[v];
                if x > best {
                    best = x;
                    arg = Some(a);
                }
            }
        }
        arg
    }

    /// The best nonempty walk from `s` under a table: its value and arcs.
    fn root(&self, s: usize, t: &Table, w: &[f64]) -> Option<(f64, Vec<usize>)> {
        let n = self.n;
        let (mut best, mut arg) = (f64::NEG_INFINITY, None);
        for &a in &self.out[s] {
            let u = self.arcs.ends[a].1;
            if u < s {
                continue;
            }
            let x = w[a] + t.value[(self.l - 1) * n + u];
            if x > best {
                best = x;
                arg = Some(a);
            }
        }
        let a0 = arg?;
        let mut walk = vec![a0];
        let (mut u, mut r) = (self.arcs.ends[a0].1, self.l - 1);
        while r > 0 {
            match self.choice(s, t, w, u, r) {
                Some(a) => {
                    walk.push(a);
                    u = self.arcs.ends[a].1;
                }
                None if u == s && t.value[r * n + u] == t.value[u] => break,
                None => {}
            }
            r -= 1;
        }
        debug_assert_eq!(u, s);
        Some((best, walk))
    }

    fn weights(&self, lambda: &[f64]) -> (Vec<f64>, f64) {
        let mut w = self.f.clone();
        let mut h = 0.0;
        for (s, &lam) in self.sides.iter().zip(lambda) {
            if lam == 0.0 {
                continue;
            }
            for a in 0..w.len() {
                w[a] -= lam * s.g[a];
            }
            h += if lam > 0.0 { lam * s.hi } else { lam * s.lo };
        }
        (w, h)
    }

    fn out_of_time(&mut self) -> bool {
        if !self.timed_out && Instant::now() >= self.deadline {
            self.timed_out = true;
        }
        self.timed_out
    }

    /// Start s's Lagrangian dual by cutting planes (Kelley), from `lambda`: each DP table's best
    /// walk W is a cut phi(lambda) >= f(W) - lambda.g(W) + h(lambda), and the next multipliers
    /// minimise the cuts' maximum (a small LP), until that model's minimum meets the best dual
    /// value found. The tables kept for the node bounds (best dual value first), or none when the
    /// start cannot beat the incumbent. Any multipliers give a valid bound (the DP is exact), so
    /// the LP's accuracy only decides how tight the bounds are.
    fn duals(&mut self, s: usize, lambda: &mut Vec<f64>, seed: Option<Seed>) -> Vec<Dual> {
        let k = self.sides.len();
        let mut kept: Vec<Dual> = Vec::new();
        let mut cuts: Vec<(f64, Vec<f64>)> = Vec::new();
        let mut lam = lambda.clone();
        let mut seed = seed;
        for _ in 0..DUAL_ITERATIONS {
            if self.out_of_time() {
                return Vec::new();
            }
            let seed = match seed.take() {
                Some(seed) => seed,
                None => match self.seed(s, &lam) {
                    Some(seed) => seed,
                    None => return Vec::new(),
                },
            };
            cuts.push(seed.cut);
            kept.push(seed.dual);
            kept.sort_by(|a, b| a.phi.total_cmp(&b.phi));
            let best_phi = kept[0].phi;
            if self.start_hopeless(&kept) {
                return Vec::new();
            }
            if k == 0 {
                break;
            }
            let Some((next, lb)) = self.kelley(&cuts) else {
                break;
            };
            if best_phi - lb <= 1e-7 * best_phi.abs().max(1.0) || next == lam {
                break;
            }
            lam = next;
        }
        kept.truncate(KEPT_TABLES);
        *lambda = kept[0].lambda.clone();
        // Multipliers around the best, one side at a time in both directions: a prefix far off
        // in g_i is bounded best by a different lambda_i than the root (the node's own dual),
        // and the smallest bound over these approximates it.
        if let Some(best) = kept.first().map(|d| d.lambda.clone()) {
            let fmax = self.f.iter().fold(0.0, |m: f64, x| m.max(x.abs()));
            for i in 0..k {
                let gmax = self.sides[i].g.iter().fold(0.0, |m: f64, x| m.max(x.abs()));
                let delta = 0.5 * best[i].abs() + 0.25 * fmax / gmax.max(1e-12);
                for dir in [1.0, -1.0] {
                    let mut lam = best.clone();
                    lam[i] += dir * delta;
                    if !self.sides[i].hi.is_finite() {
                        lam[i] = lam[i].min(0.0);
                    }
                    if !self.sides[i].lo.is_finite() {
                        lam[i] = lam[i].max(0.0);
                    }
                    if lam[i] == best[i] {
                        continue;
                    }
                    let (w, h) = self.weights(&lam);
                    let table = self.table(s, &w);
                    self.duals += 1;
                    let phi = self
                        .root(s, &table, &w)
                        .map_or(f64::NEG_INFINITY, |r| r.0 + h);
                    let by_len = self.by_len(s, &table, &w, h);
                    kept.push(Dual {
                        lambda: lam,
                        w,
                        h,
                        table,
                        phi,
                        by_len,
                    });
                }
            }
        }
        kept
    }

    /// The multipliers minimising the cutting-plane model max_j (f_j - lambda.g_j) + h(lambda)
    /// within a box, and the model's minimum (a lower bound on the dual within the box).
    fn kelley(&self, cuts: &[(f64, Vec<f64>)]) -> Option<(Vec<f64>, f64)> {
        use microlp::{ComparisonOp, LinearExpr, OptimizationDirection, Problem, SolveOutcome};
        let fmax = self
            .f
            .iter()
            .fold(0.0, |m: f64, x| m.max(x.abs()))
            .max(1e-12);
        let mut p = Problem::new(OptimizationDirection::Minimize);
        let z = p.add_var(1.0, (f64::NEG_INFINITY, f64::INFINITY));
        let mut vars = Vec::with_capacity(self.sides.len());
        for side in &self.sides {
            let gmax = side
                .g
                .iter()
                .fold(0.0, |m: f64, x| m.max(x.abs()))
                .max(1e-12);
            let cap = LAMBDA_CAP * fmax / gmax;
            let plus = side.hi.is_finite().then(|| p.add_var(side.hi, (0.0, cap)));
            let minus = side.lo.is_finite().then(|| p.add_var(-side.lo, (0.0, cap)));
            vars.push((plus, minus));
        }
        for (fw, gw) in cuts {
            let mut e = LinearExpr::empty();
            e.add(z, 1.0);
            for (i, &(plus, minus)) in vars.iter().enumerate() {
                if let Some(v) = plus {
                    e.add(v, gw[i]);
                }
                if let Some(v) = minus {
                    e.add(v, -gw[i]);
                }
            }
            p.add_constraint(e, ComparisonOp::Ge, *fw);
        }
        let solved = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| p.solve())).ok()?;
        let Ok(SolveOutcome::Solution(sol)) = solved else {
            return None;
        };
        let lam = vars
            .iter()
            .map(|&(plus, minus)| {
                plus.map_or(0.0, |v| sol.var_value(v)) - minus.map_or(0.0, |v| sol.var_value(v))
            })
            .collect();
        Some((lam, sol.objective()))
    }

    /// Runs the search from the given incumbent.
    pub(crate) fn run(mut self, start: Option<&[u32]>) -> WalkFound {
        let n = self.n;
        if self.sides.iter().all(|s| s.lo <= 0.0 && s.hi >= 0.0) {
            self.best = Some((0.0, 0, Vec::new()));
        }
        if let Some(flows) = start
            && let Some(walk) = walk_of(self.arcs, flows)
        {
            self.offer(&walk);
        }
        // The first start, the one with the best multiplier-free bound, has its dual solved
        // and is searched; every other start is then bounded at those multipliers (one table,
        // which seeds its own dual) and searched best bound first, while its bound can beat
        // the incumbent.
        let mut lambda = vec![0.0; self.sides.len()];
        // Per start, the best bound known so far, while it is not yet searched or pruned
        // (None then): what the walks not searched may be worth when the time runs out.
        let mut open: Vec<Option<f64>> = vec![None; n];
        for s in 0..n {
            let t = self.table(s, &self.f);
            self.duals += 1;
            if let Some((b, walk)) = self.root(s, &t, &self.f) {
                self.offer(&walk);
                open[s] = Some(b);
            }
        }
        let open_bound = |open: &[Option<f64>]| {
            open.iter()
                .flatten()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max)
        };
        let Some(s_first) = (0..n)
            .filter(|&s| open[s].is_some())
            .max_by(|&a, &b| open[a].unwrap().total_cmp(&open[b].unwrap()))
        else {
            return self.found(f64::NEG_INFINITY);
        };
        let duals = self.duals(s_first, &mut lambda, None);
        if self.timed_out {
            return self.found(open_bound(&open));
        }
        if !duals.is_empty() {
            open[s_first] = Some(duals[0].phi);
            self.search_from(s_first, &duals);
            if self.timed_out {
                return self.found(open_bound(&open));
            }
        }
        open[s_first] = None;
        let mut order: Vec<(f64, usize, Seed)> = Vec::new();
        for s in 0..n {
            if open[s].is_none() {
                continue;
            }
            if self.out_of_time() {
                return self.found(open_bound(&open));
            }
            match self.seed(s, &lambda) {
                Some(seed) => {
                    open[s] = Some(seed.dual.phi);
                    order.push((seed.dual.phi, s, seed));
                }
                None => open[s] = None,
            }
        }
        order.sort_by(|a, b| b.0.total_cmp(&a.0));
        for (_, s, seed) in order {
            if !self.start_hopeless(std::slice::from_ref(&seed.dual)) {
                let mut lam = lambda.clone();
                let duals = self.duals(s, &mut lam, Some(seed));
                if self.timed_out {
                    return self.found(open_bound(&open));
                }
                if !duals.is_empty() {
                    open[s] = Some(duals[0].phi);
                    self.search_from(s, &duals);
                    if self.timed_out {
                        return self.found(open_bound(&open));
                    }
                }
            }
            open[s] = None;
        }
        self.found(f64::NEG_INFINITY)
    }

    /// Start s's table at the multipliers `lambda`: its dual value there bounds every walk
    /// from s, and seeds its cutting planes.
    fn seed(&mut self, s: usize, lambda: &[f64]) -> Option<Seed> {
        let (w, h) = self.weights(lambda);
        let table = self.table(s, &w);
        self.duals += 1;
        let (root, walk) = self.root(s, &table, &w)?;
        self.offer(&walk);
        let by_len = self.by_len(s, &table, &w, h);
        Some(Seed {
            cut: self.cut(&walk),
            dual: Dual {
                lambda: lambda.to_vec(),
                w,
                h,
                table,
                phi: root + h,
                by_len,
            },
        })
    }

    /// The dual bound of a table on the walks from s of at most r transitions, r = 0..=l.
    fn by_len(&self, s: usize, t: &Table, w: &[f64], h: f64) -> Vec<f64> {
        let n = self.n;
        let mut v = vec![f64::NEG_INFINITY; self.l + 1];
        for r in 1..=self.l {
            for &a in &self.out[s] {
                let u = self.arcs.ends[a].1;
                if u >= s {
                    v[r] = v[r].max(w[a] + t.value[(r - 1) * n + u] + h);
                }
            }
        }
        v
    }

    /// Whether a start's tables leave it nothing better than the incumbent nor a shorter tie.
    fn start_hopeless(&self, duals: &[Dual]) -> bool {
        let r = match &self.best {
            Some((_, bl, _)) if self.ties => bl.saturating_sub(1).min(self.l),
            _ => 0,
        };
        let full = duals.iter().map(|d| d.phi).fold(f64::INFINITY, f64::min);
        let short = duals
            .iter()
            .map(|d| d.by_len[r])
            .fold(f64::INFINITY, f64::min);
        self.hopeless(full, short, 2)
    }

    /// A walk's f and g_i sums: its cutting plane.
    fn cut(&self, walk: &[usize]) -> (f64, Vec<f64>) {
        let fw: f64 = walk.iter().map(|&a| self.f[a]).sum();
        let gw: Vec<f64> = self
            .sides
            .iter()
            .map(|side| walk.iter().map(|&a| side.g[a]).sum())
            .collect();
        (fw, gw)
    }

    /// The branch and bound over the walks from s with its tables.
    fn search_from(&mut self, s: usize, duals: &[Dual]) {
        let (n, l) = (self.n, self.l);
        // Reachability per side: the most and the least g_i any completion adds.
        let mut reach = Vec::with_capacity(self.sides.len());
        for side in &self.sides {
            let hi = self.table(s, &side.g);
            let neg: Vec<f64> = side.g.iter().map(|x| -x).collect();
            let lo = self.table(s, &neg);
            self.duals += 2;
            reach.push((hi.value, lo.value));
        }
        // Shortest return to s from each state.
        let dist: Vec<usize> = (0..n)
            .map(|v| {
                (0..=l)
                    .find(|&r| duals[0].table.value[r * n + v] > f64::NEG_INFINITY)
                    .unwrap_or(usize::MAX)
            })
            .collect();
        // Passes with a floor below the start's bound, lowered until a walk clears it: the
        // first walks found in a plain depth-first search are poor, and the search spends most
        // of its nodes below a good walk it has not found yet. A pass explores only nodes
        // bounded above its floor; once the incumbent v is such that nothing at or below the
        // floor can beat or tie it (v - margin >= floor), that pass was the whole search.
        let phi = duals[0].phi;
        let mut delta = FLOOR_FIRST * phi.abs().max(1.0);
        loop {
            let floor = phi - delta;
            self.floor = if floor > self.threshold(2) {
                floor
            } else {
                f64::NEG_INFINITY
            };
            self.memo.clear();
            let mut node = Node {
                s,
                walk: Vec::with_capacity(l),
                fp: 0.0,
                gp: vec![0.0; self.sides.len()],
                duals,
                reach: &reach,
                dist: &dist,
                bufs: vec![Vec::new(); l + 1],
            };
            self.dfs(&mut node, s);
            let done = self.floor == f64::NEG_INFINITY
                || self
                    .best
                    .as_ref()
                    .is_some_and(|b| b.0 - self.margin(b.0) >= self.floor);
            if done || self.timed_out {
                break;
            }
            delta *= FLOOR_GROWTH;
        }
        self.floor = f64::NEG_INFINITY;
    }

    /// The outcome; `open_bound` bounds the walks not searched when the time ran out.
    fn found(&self, open_bound: f64) -> WalkFound {
        let sign = if self.req.objective.maximise() {
            1.0
        } else {
            -1.0
        };
        let best_v = self.best.as_ref().map(|b| b.0);
        let flows = self.best.as_ref().map(|(_, _, walk)| {
            let mut f = vec![0u32; self.arcs.list.len()];
            for &a in walk {
                f[a] += 1;
            }
            f
        });
        let optimal = !self.timed_out;
        let bound = if optimal {
            best_v
        } else {
            Some(open_bound.max(best_v.unwrap_or(f64::NEG_INFINITY))).filter(|b| b.is_finite())
        };
        WalkFound {
            flows,
            optimal,
            bound: bound.map(|b| sign * b),
            nodes: self.nodes,
            duals: self.duals,
        }
    }

    /// A child's bounds through arc a (to u): over every completion with `left` transitions
    /// at most, and over those with `short_r` at most; the smallest over the tables.
    fn bounds(
        &self,
        node: &Node<'_>,
        base: &[f64],
        a: usize,
        left: usize,
        short_r: usize,
        min_len: usize,
    ) -> (f64, f64) {
        let n = self.n;
        let u = self.arcs.ends[a].1;
        let (mut full, mut short) = (f64::INFINITY, f64::INFINITY);
        for (d, b) in node.duals.iter().zip(base) {
            let b = b + d.w[a];
            full = full.min(b + d.table.value[left * n + u]);
            short = short.min(b + d.table.value[short_r * n + u]);
            if self.hopeless(full, short, min_len) {
                break;
            }
        }
        (full, short)
    }

    fn dfs(&mut self, node: &mut Node<'_>, v: usize) {
        self.nodes += 1;
        if self.nodes.is_multiple_of(4096) && self.out_of_time() {
            return;
        }
        if self.timed_out {
            return;
        }
        let n = self.n;
        let k = node.walk.len();
        if k >= self.l {
            return;
        }
        if k > 0 && self.sides.len() < 5 {
            let mut key: Key = [0; 6];
            key[0] = v as i64;
            key[1] = (node.fp / self.quanta[0]).round() as i64;
            for i in 0..self.sides.len() {
                key[2 + i] = (node.gp[i] / self.quanta[1 + i]).round() as i64;
            }
            let full = self.memo.len() >= MEMO_CAP;
            match self.memo.get_mut(&key) {
                Some(seen) if (*seen as usize) <= k => return,
                Some(seen) => *seen = k as u16,
                None if !full => {
                    self.memo.insert(key, k as u16);
                }
                None => {}
            }
        }
        let left = self.l - k - 1;
        // Per table, the prefix's part of the bound: f - lambda.g so far, plus h.
        let mut base = [0.0; MAX_TABLES];
        for (j, d) in node.duals.iter().enumerate() {
            let mut b = node.fp + d.h;
            for i in 0..self.sides.len() {
                b -= d.lambda[i] * node.gp[i];
            }
            base[j] = b;
        }
        let mut kids = std::mem::take(&mut node.bufs[k]);
        kids.clear();
        for &a in &self.out[v] {
            let u = self.arcs.ends[a].1;
            if u < node.s {
                continue;
            }
            if node.dist[u] > left {
                continue;
            }
            let mut ok = true;
            for (i, side) in self.sides.iter().enumerate() {
                let g = node.gp[i] + side.g[a];
                let (hi, lo) = (&node.reach[i].0, &node.reach[i].1);
                if g + hi[left * n + u] < side.lo - side.tol
                    || g - lo[left * n + u] > side.hi + side.tol
                {
                    ok = false;
                    break;
                }
            }
            if !ok {
                continue;
            }
            // Two bounds: over every completion, and over those that keep the walk shorter
            // than the incumbent (what a tie needs); a child is kept while either can pay.
            let min_len = k + 1 + node.dist[u];
            let short_r = self.short_left(k).min(left);
            let (full, short) = self.bounds(node, &base, a, left, short_r, min_len);
            if self.hopeless(full, short, min_len) {
                continue;
            }
            kids.push((full, short, short_r, a));
        }
        kids.sort_by(|x, y| y.0.total_cmp(&x.0));
        for j in 0..kids.len() {
            let (full, mut short, short_r, a) = kids[j];
            let u = self.arcs.ends[a].1;
            // The incumbent may have improved since the bounds were taken. A shorter one only
            // makes `short` cover more completions than it needs to; a longer one (a better
            // walk) needs more: then it is taken again.
            let min_len = k + 1 + node.dist[u];
            if self.short_left(k).min(left) > short_r {
                short = self
                    .bounds(node, &base, a, left, self.short_left(k).min(left), min_len)
                    .1;
            }
            if self.hopeless(full, short, min_len) {
                continue;
            }
            node.walk.push(a);
            node.fp += self.f[a];
            for (i, side) in self.sides.iter().enumerate() {
                node.gp[i] += side.g[a];
            }
            if u == node.s {
                let walk = node.walk.clone();
                self.offer(&walk);
            }
            self.dfs(node, u);
            node.walk.pop();
            node.fp -= self.f[a];
            for (i, side) in self.sides.iter().enumerate() {
                node.gp[i] -= side.g[a];
            }
            if self.timed_out {
                break;
            }
        }
        node.bufs[k] = kids;
    }
}

struct Node<'t> {
    s: usize,
    walk: Vec<usize>,
    fp: f64,
    gp: Vec<f64>,
    duals: &'t [Dual],
    reach: &'t [(Vec<f64>, Vec<f64>)],
    dist: &'t [usize],
    bufs: Vec<Vec<(f64, f64, usize, usize)>>,
}

/// Partial walks from the same start that end in the same state with the same sums (f and every
/// g_i, to a billionth of their range) have the same completions, whatever their order: the
/// same cycles walked in another order, most often. The first one explored, with no more
/// transitions used, has already offered every completion that beats the incumbent (which only
/// improves), so the others are skipped. Bounded: past `MEMO_CAP` entries nothing is added.
const MEMO_CAP: usize = 1 << 19;

type Key = [i64; 6];

#[derive(Default)]
struct KeyHasher(u64);

impl std::hash::Hasher for KeyHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    // The key's i64s arrive here as one slice of bytes: a word at a time.
    fn write(&mut self, bytes: &[u8]) {
        let mut words = bytes.chunks_exact(8);
        for w in &mut words {
            let v = u64::from_le_bytes(w.try_into().expect("8 bytes"));
            self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(0x517c_c1b7_2722_0a95);
        }
        for &b in words.remainder() {
            self.0 = (self.0.rotate_left(5) ^ b as u64).wrapping_mul(0x517c_c1b7_2722_0a95);
        }
    }
    fn write_i64(&mut self, v: i64) {
        self.0 = (self.0.rotate_left(5) ^ v as u64).wrapping_mul(0x517c_c1b7_2722_0a95);
    }
    fn write_usize(&mut self, v: usize) {
        self.write_i64(v as i64);
    }
}

type Memo = std::collections::HashMap<Key, u16, std::hash::BuildHasherDefault<KeyHasher>>;

/// A closed walk through the arcs of connected flows (Hierholzer), or None if they are not one
/// connected circulation.
fn walk_of(arcs: &Arcs, flows: &[u32]) -> Option<Vec<usize>> {
    let total: u32 = flows.iter().sum();
    let first = (0..flows.len()).find(|&a| flows[a] > 0)?;
    let n = arcs.states.len();
    let mut left: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (a, &k) in flows.iter().enumerate() {
        for _ in 0..k {
            left[arcs.ends[a].0].push(a);
        }
    }
    let mut stack = vec![(arcs.ends[first].0, usize::MAX)];
    let mut walk = Vec::with_capacity(total as usize);
    while let Some(&(v, via)) = stack.last() {
        if let Some(a) = left[v].pop() {
            stack.push((arcs.ends[a].1, a));
        } else {
            stack.pop();
            if via != usize::MAX {
                walk.push(via);
            }
        }
    }
    walk.reverse();
    (walk.len() == total as usize).then_some(walk)
}
