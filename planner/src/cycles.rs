//! Simple cycles c_i of the transition graph: Johnson's circuit algorithm (1975).
//!
//! petgraph has no circuit enumeration (its `johnson` is the all-pairs shortest-path algorithm),
//! so this builds one on petgraph's `tarjan_scc`. With an upper bound on the cycle length the
//! blocking rule of Johnson's algorithm would be wrong (a state blocked because a path through it
//! was too long may still close a shorter cycle later), so bounded searches use a depth-limited
//! search instead, with the same "lowest state first" rule that makes each cycle appear once.

use crate::graph::Graph;
use crate::model::State;
use petgraph::algo::tarjan_scc;
use petgraph::graph::DiGraph;
use thiserror::Error;

/// Bounds on the number of transitions (= states) of the cycles wanted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleBounds {
    pub min_len: usize,
    pub max_len: Option<usize>,
}

impl Default for CycleBounds {
    fn default() -> Self {
        CycleBounds {
            min_len: 2,
            max_len: None,
        }
    }
}

impl CycleBounds {
    /// Cycles of `min..=max` transitions.
    pub fn between(min_len: usize, max_len: usize) -> CycleBounds {
        CycleBounds {
            min_len,
            max_len: Some(max_len),
        }
    }

    fn admits(&self, len: usize) -> bool {
        len >= self.min_len && self.max_len.is_none_or(|m| len <= m)
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CycleError {
    #[error(
        "more than {limit} simple cycles: use the arc-flow formulation or bound the cycle length"
    )]
    TooMany { limit: usize },
}

/// The graph's states renumbered 0..k with adjacency lists, lowest state first.
struct Compact {
    states: Vec<State>,
    adj: Vec<Vec<usize>>,
}

impl Compact {
    fn new(graph: &Graph) -> Compact {
        let states = graph.states();
        let n = graph.model().state_count();
        let mut pos = vec![usize::MAX; n];
        for (i, s) in states.iter().enumerate() {
            pos[s.index()] = i;
        }
        let adj = states
            .iter()
            .map(|&s| {
                graph
                    .successors(s)
                    .into_iter()
                    .map(|t| pos[t.index()])
                    .collect()
            })
            .collect();
        Compact { states, adj }
    }
}

/// Calls `visit` with every simple cycle (its states, starting at its lowest state) whose length
/// is within `bounds`, until `visit` returns false. Returns the number of cycles visited.
pub fn for_each_cycle(
    graph: &Graph,
    bounds: CycleBounds,
    mut visit: impl FnMut(&[State]) -> bool,
) -> usize {
    let c = Compact::new(graph);
    let mut count = 0usize;
    let mut out: Vec<State> = Vec::new();
    let mut emit = |path: &[usize]| -> bool {
        if !bounds.admits(path.len()) {
            return true;
        }
        count += 1;
        out.clear();
        out.extend(path.iter().map(|&i| c.states[i]));
        visit(&out)
    };
    match bounds.max_len {
        None => johnson(&c, &mut emit),
        Some(max) => bounded(&c, max, &mut emit),
    }
    count
}

/// All simple cycles within `bounds`, at most `limit` of them.
pub fn simple_cycles(
    graph: &Graph,
    bounds: CycleBounds,
    limit: usize,
) -> Result<Vec<Vec<State>>, CycleError> {
    let mut cycles = Vec::new();
    let mut over = false;
    for_each_cycle(graph, bounds, |c| {
        if cycles.len() >= limit {
            over = true;
            return false;
        }
        cycles.push(c.to_vec());
        true
    });
    if over {
        Err(CycleError::TooMany { limit })
    } else {
        Ok(cycles)
    }
}

/// The number of simple cycles within `bounds` (no storage).
pub fn count_cycles(graph: &Graph, bounds: CycleBounds) -> usize {
    for_each_cycle(graph, bounds, |_| true)
}

/// Johnson's algorithm: for each start s in increasing order, search the strongly connected
/// component of s in the subgraph of states >= s, blocking states that cannot reach s.
fn johnson(c: &Compact, emit: &mut impl FnMut(&[usize]) -> bool) {
    let n = c.states.len();
    let mut blocked = vec![false; n];
    let mut b_lists: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut in_comp = vec![false; n];
    let mut stack: Vec<usize> = Vec::new();
    for s in 0..n {
        // The subgraph of states >= s, as a petgraph graph for tarjan_scc.
        let mut sub: DiGraph<(), ()> = DiGraph::with_capacity(n - s, 0);
        let nodes: Vec<_> = (s..n).map(|_| sub.add_node(())).collect();
        for v in s..n {
            for &w in &c.adj[v] {
                if w >= s {
                    sub.add_edge(nodes[v - s], nodes[w - s], ());
                }
            }
        }
        let comp = tarjan_scc(&sub)
            .into_iter()
            .find(|comp| comp.iter().any(|&x| x.index() == 0));
        let Some(comp) = comp else { continue };
        if comp.len() < 2 {
            continue;
        }
        in_comp.iter_mut().for_each(|x| *x = false);
        for x in &comp {
            let v = x.index() + s;
            in_comp[v] = true;
            blocked[v] = false;
            b_lists[v].clear();
        }
        let mut go_on = true;
        circuit(
            c,
            s,
            s,
            &in_comp,
            &mut blocked,
            &mut b_lists,
            &mut stack,
            emit,
            &mut go_on,
        );
        if !go_on {
            return;
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn circuit(
    c: &Compact,
    v: usize,
    s: usize,
    in_comp: &[bool],
    blocked: &mut [bool],
    b_lists: &mut [Vec<usize>],
    stack: &mut Vec<usize>,
    emit: &mut impl FnMut(&[usize]) -> bool,
    go_on: &mut bool,
) -> bool {
    let mut found = false;
    stack.push(v);
    blocked[v] = true;
    for &w in &c.adj[v] {
        if !*go_on {
            break;
        }
        if !in_comp[w] {
            continue;
        }
        if w == s {
            if !emit(stack) {
                *go_on = false;
            }
            found = true;
        } else if !blocked[w] && circuit(c, w, s, in_comp, blocked, b_lists, stack, emit, go_on) {
            found = true;
        }
    }
    if found {
        unblock(v, blocked, b_lists);
    } else {
        for &w in &c.adj[v] {
            if in_comp[w] && !b_lists[w].contains(&v) {
                b_lists[w].push(v);
            }
        }
    }
    stack.pop();
    found
}

fn unblock(u: usize, blocked: &mut [bool], b_lists: &mut [Vec<usize>]) {
    let mut todo = vec![u];
    while let Some(u) = todo.pop() {
        if !blocked[u] {
            continue;
        }
        blocked[u] = false;
        todo.append(&mut b_lists[u]);
    }
}

/// Depth-limited enumeration: each cycle is found once, from its lowest state, going only
/// through higher states that are not yet on the path.
fn bounded(c: &Compact, max_len: usize, emit: &mut impl FnMut(&[usize]) -> bool) {
    let n = c.states.len();
    let mut on_path = vec![false; n];
    let mut path = Vec::with_capacity(max_len);
    for s in 0..n {
        path.clear();
        path.push(s);
        on_path[s] = true;
        let go_on = extend(c, s, max_len, &mut path, &mut on_path, emit);
        on_path[s] = false;
        if !go_on {
            return;
        }
    }
}

fn extend(
    c: &Compact,
    s: usize,
    max_len: usize,
    path: &mut Vec<usize>,
    on_path: &mut [bool],
    emit: &mut impl FnMut(&[usize]) -> bool,
) -> bool {
    let Some(&v) = path.last() else { return true };
    for &w in &c.adj[v] {
        if w == s {
            if !emit(path) {
                return false;
            }
        } else if w > s && !on_path[w] && path.len() < max_len {
            path.push(w);
            on_path[w] = true;
            let go_on = extend(c, s, max_len, path, on_path, emit);
            on_path[w] = false;
            path.pop();
            if !go_on {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::Transition;
    use crate::model::Model;

    /// sum_{k=2..n} C(n,k) (k-1)!: the simple cycles of the complete digraph on n nodes.
    fn complete_count(n: u64) -> u64 {
        let mut total = 0;
        for k in 2..=n {
            let mut c = 1u64; // C(n, k)
            for i in 0..k {
                c = c * (n - i) / (i + 1);
            }
            let f: u64 = (1..k).product();
            total += c * f;
        }
        total
    }

    /// A complete digraph on `n` states (a 1-limb model with n behaviours).
    fn complete(n: usize) -> Graph {
        Graph::complete(Model::new(1, n).unwrap())
    }

    #[test]
    fn complete_digraph_counts_match_the_formula() {
        for n in 3..=8 {
            let g = complete(n);
            assert_eq!(
                count_cycles(&g, CycleBounds::default()) as u64,
                complete_count(n as u64),
                "n = {n}"
            );
        }
        assert_eq!(complete_count(8), 16_064);
        let g = Graph::complete(Model::sma(3).unwrap());
        assert_eq!(count_cycles(&g, CycleBounds::default()), 16_064);
    }

    #[test]
    fn bounded_lengths_match_the_unbounded_search() {
        let g = Graph::complete(Model::sma(3).unwrap());
        let all = simple_cycles(&g, CycleBounds::default(), 100_000).unwrap();
        for (lo, hi) in [(2, 2), (3, 4), (2, 8), (5, 6)] {
            let want = all.iter().filter(|c| (lo..=hi).contains(&c.len())).count();
            assert_eq!(count_cycles(&g, CycleBounds::between(lo, hi)), want);
        }
        // Length k cycles of K8: C(8,k)(k-1)!.
        assert_eq!(count_cycles(&g, CycleBounds::between(3, 3)), 56 * 2);
    }

    #[test]
    fn cycles_are_simple_closed_and_allowed() {
        let m = Model::sma(3).unwrap();
        let mut g = Graph::complete(m);
        g.apply_stuck_limb(m.stuck_limb(2, 0).unwrap());
        g.remove_transition(Transition::new(
            m.parse_state("000").unwrap(),
            m.parse_state("001").unwrap(),
        ));
        let cycles = simple_cycles(&g, CycleBounds::default(), 1000).unwrap();
        // K4 has 20 cycles; removing one arc drops those using it: 1 + 2 + 2 = 5.
        assert_eq!(cycles.len(), 15);
        for c in &cycles {
            let mut sorted = c.clone();
            sorted.sort();
            sorted.dedup();
            assert_eq!(sorted.len(), c.len());
            assert_eq!(c.iter().min(), c.first());
            for i in 0..c.len() {
                assert!(g.contains(Transition::new(c[i], c[(i + 1) % c.len()])));
            }
        }
        assert_eq!(
            simple_cycles(&g, CycleBounds::default(), 3),
            Err(CycleError::TooMany { limit: 3 })
        );
    }
}
