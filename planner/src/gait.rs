//! From the ILP's circulation to something the robot can run.
//!
//! The paper's gait L is a circulation: an integer number of uses per arc, balanced at every
//! state. A robot needs an order: one closed walk through every chosen arc as often as chosen (an
//! Eulerian circuit, which exists when the circulation is balanced and connected). This module
//! builds that walk, decomposes a walk into simple cycles with counts (the paper's figures), and
//! finds transit paths between states.

use crate::graph::{Graph, Transition};
use crate::model::{Model, State};
use crate::rewards::{Reward, Rewards};
use std::collections::{BTreeMap, VecDeque};
use thiserror::Error;

/// Errors turning arcs into a gait.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum GaitError {
    #[error("a gait must end where it starts ({first} ... {last})")]
    NotClosed { first: String, last: String },
    #[error("transition {0} is not allowed")]
    NotAllowed(String),
    #[error("state {0} is entered and left a different number of times")]
    NotBalanced(String),
    #[error("the chosen transitions form {0} separate loops, not one walk")]
    NotConnected(usize),
    #[error("the gait does not pass through the start state {0}")]
    StartNotInGait(String),
}

/// A circulation L: how many times each transition is used. Zero entries are never stored.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Circulation {
    uses: BTreeMap<Transition, u32>,
}

impl Circulation {
    pub fn new() -> Circulation {
        Circulation::default()
    }

    /// Adds `count` uses of a transition.
    pub fn add(&mut self, t: Transition, count: u32) {
        if count > 0 {
            *self.uses.entry(t).or_insert(0) += count;
        }
    }

    /// The uses of every transition used at least once, sorted by transition.
    pub fn iter(&self) -> impl Iterator<Item = (Transition, u32)> + '_ {
        self.uses.iter().map(|(&t, &c)| (t, c))
    }

    pub fn uses(&self, t: Transition) -> u32 {
        self.uses.get(&t).copied().unwrap_or(0)
    }

    /// len(L): the number of transitions.
    pub fn len(&self) -> usize {
        self.uses.values().map(|&c| c as usize).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.uses.is_empty()
    }

    /// The states the circulation passes through, sorted.
    pub fn states(&self) -> Vec<State> {
        let mut v: Vec<State> = self.uses.keys().flat_map(|t| [t.from, t.to]).collect();
        v.sort_unstable();
        v.dedup();
        v
    }

    /// Whether every state is left as often as it is entered.
    pub fn unbalanced_state(&self) -> Option<State> {
        let mut net: BTreeMap<State, i64> = BTreeMap::new();
        for (t, c) in self.iter() {
            *net.entry(t.from).or_insert(0) += c as i64;
            *net.entry(t.to).or_insert(0) -= c as i64;
        }
        net.into_iter().find(|&(_, v)| v != 0).map(|(s, _)| s)
    }

    /// The connected parts of the circulation, each as its sorted list of states. (For a
    /// balanced circulation weak and strong connectivity coincide.)
    pub fn components(&self) -> Vec<Vec<State>> {
        let states = self.states();
        let pos = |s: State| states.binary_search(&s).unwrap_or(0);
        let mut parent: Vec<usize> = (0..states.len()).collect();
        fn find(p: &mut [usize], mut i: usize) -> usize {
            while p[i] != i {
                p[i] = p[p[i]];
                i = p[i];
            }
            i
        }
        for t in self.uses.keys() {
            let a = find(&mut parent, pos(t.from));
            let b = find(&mut parent, pos(t.to));
            parent[a] = b;
        }
        let mut groups: BTreeMap<usize, Vec<State>> = BTreeMap::new();
        for (i, &s) in states.iter().enumerate() {
            let r = find(&mut parent, i);
            groups.entry(r).or_default().push(s);
        }
        let mut v: Vec<Vec<State>> = groups.into_values().collect();
        v.sort();
        v
    }

    /// The summed reward J(L) = sum of uses x R.
    pub fn reward(&self, rewards: &Rewards) -> Option<Reward> {
        let mut total = Reward::ZERO;
        for (t, c) in self.iter() {
            total += rewards.mean(t)? * c as f64;
        }
        Some(total)
    }
}

/// A gait the robot can run: a closed walk, first state = last state, repeated forever. The
/// empty gait (no transitions) means standing still.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Gait {
    walk: Vec<State>,
}

/// A simple cycle of a gait and how many times the gait goes round it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CycleCount {
    /// The cycle's states, starting at its lowest state, without repeating it at the end.
    pub states: Vec<State>,
    pub count: u32,
}

impl Gait {
    /// The gait that does nothing.
    pub fn empty() -> Gait {
        Gait::default()
    }

    /// A closed walk given state by state (first = last), checked against `graph`.
    pub fn from_walk(walk: Vec<State>, graph: &Graph) -> Result<Gait, GaitError> {
        let m = graph.model();
        if walk.len() <= 1 {
            return Ok(Gait::empty());
        }
        let (first, last) = (walk[0], walk[walk.len() - 1]);
        if first != last {
            return Err(GaitError::NotClosed {
                first: m.format_state(first),
                last: m.format_state(last),
            });
        }
        for w in walk.windows(2) {
            let t = Transition::new(w[0], w[1]);
            if !graph.contains(t) {
                return Err(GaitError::NotAllowed(transition_name(&m, t)));
            }
        }
        Ok(Gait { walk })
    }

    /// The Eulerian circuit of a balanced, connected circulation (Hierholzer's algorithm),
    /// starting at `start` when given (it must be on the circulation), else at the circulation's
    /// lowest state. Deterministic: among the arcs left, a state always leaves by the lowest one.
    pub fn from_circulation(
        c: &Circulation,
        start: Option<State>,
        model: &Model,
    ) -> Result<Gait, GaitError> {
        if c.is_empty() {
            return Ok(Gait::empty());
        }
        if let Some(s) = c.unbalanced_state() {
            return Err(GaitError::NotBalanced(model.format_state(s)));
        }
        let parts = c.components();
        if parts.len() > 1 {
            return Err(GaitError::NotConnected(parts.len()));
        }
        let states = c.states();
        let start = match start {
            Some(s) if states.binary_search(&s).is_ok() => s,
            Some(s) => return Err(GaitError::StartNotInGait(model.format_state(s))),
            None => states[0],
        };
        // Remaining uses per state, in reverse order so that pop() yields the lowest arc first.
        let mut out: BTreeMap<State, Vec<(State, u32)>> = BTreeMap::new();
        for (t, k) in c.iter() {
            out.entry(t.from).or_default().push((t.to, k));
        }
        for v in out.values_mut() {
            v.reverse();
        }
        let mut stack = vec![start];
        let mut walk = Vec::with_capacity(c.len() + 1);
        while let Some(&u) = stack.last() {
            let next = out.get_mut(&u).and_then(|v| {
                let (to, k) = v.last_mut()?;
                let to = *to;
                *k -= 1;
                if *k == 0 {
                    v.pop();
                }
                Some(to)
            });
            match next {
                Some(v) => stack.push(v),
                None => {
                    walk.push(u);
                    stack.pop();
                }
            }
        }
        walk.reverse();
        Ok(Gait { walk })
    }

    /// The walk, first state = last state (empty for the empty gait).
    pub fn walk(&self) -> &[State] {
        &self.walk
    }

    /// The number of transitions in one period, len(L).
    pub fn len(&self) -> usize {
        self.walk.len().saturating_sub(1)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn start(&self) -> Option<State> {
        self.walk.first().copied()
    }

    /// The transitions in walking order.
    pub fn transitions(&self) -> impl Iterator<Item = Transition> + '_ {
        self.walk.windows(2).map(|w| Transition::new(w[0], w[1]))
    }

    /// The circulation this walk runs.
    pub fn circulation(&self) -> Circulation {
        let mut c = Circulation::new();
        for t in self.transitions() {
            c.add(t, 1);
        }
        c
    }

    /// J(L) of one period; None if a transition has no reward.
    pub fn reward(&self, rewards: &Rewards) -> Option<Reward> {
        let mut total = Reward::ZERO;
        for t in self.transitions() {
            total += rewards.mean(t)?;
        }
        Some(total)
    }

    /// The same gait entered at `s` (a rotation of the walk), if the gait visits `s`.
    pub fn starting_at(&self, s: State) -> Option<Gait> {
        let k = self.walk[..self.len()].iter().position(|&x| x == s)?;
        let mut walk: Vec<State> = self.walk[k..self.len()].to_vec();
        walk.extend_from_slice(&self.walk[..=k]);
        Some(Gait { walk })
    }

    /// Splits the walk into simple cycles (each time a state repeats, the loop since its last
    /// visit is cut out), counted by cycle, in order of first appearance.
    pub fn cycles(&self) -> Vec<CycleCount> {
        let mut found: Vec<CycleCount> = Vec::new();
        let mut path: Vec<State> = Vec::new();
        for &s in &self.walk {
            if let Some(k) = path.iter().position(|&x| x == s) {
                let cycle = canonical(&path[k..]);
                path.truncate(k);
                match found.iter_mut().find(|c| c.states == cycle) {
                    Some(c) => c.count += 1,
                    None => found.push(CycleCount {
                        states: cycle,
                        count: 1,
                    }),
                }
            }
            path.push(s);
        }
        found
    }
}

/// A cycle rotated to start at its lowest state, so equal cycles compare equal.
fn canonical(cycle: &[State]) -> Vec<State> {
    let k = (0..cycle.len()).min_by_key(|&i| cycle[i]).unwrap_or(0);
    cycle[k..].iter().chain(&cycle[..k]).copied().collect()
}

/// "000->111".
pub fn transition_name(m: &Model, t: Transition) -> String {
    format!("{}->{}", m.format_state(t.from), m.format_state(t.to))
}

/// The shortest allowed path (fewest transitions) from `from` to `to`, both ends included;
/// `[from]` when they are equal, None when `to` cannot be reached.
pub fn transit_path(graph: &Graph, from: State, to: State) -> Option<Vec<State>> {
    if !graph.contains_state(from) || !graph.contains_state(to) {
        return None;
    }
    if from == to {
        return Some(vec![from]);
    }
    let n = graph.model().state_count();
    let mut prev: Vec<Option<State>> = vec![None; n];
    let mut queue = VecDeque::from([from]);
    prev[from.index()] = Some(from);
    while let Some(u) = queue.pop_front() {
        for v in graph.successors(u) {
            if prev[v.index()].is_none() {
                prev[v.index()] = Some(u);
                if v == to {
                    let mut path = vec![to];
                    let mut x = to;
                    while x != from {
                        x = prev[x.index()]?;
                        path.push(x);
                    }
                    path.reverse();
                    return Some(path);
                }
                queue.push_back(v);
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn st(m: &Model, s: &str) -> State {
        m.parse_state(s).unwrap()
    }

    #[test]
    fn euler_circuit_uses_every_arc_with_multiplicity() {
        let m = Model::sma(3).unwrap();
        let g = Graph::complete(m);
        let mut c = Circulation::new();
        // Two triangles sharing 000, one of them twice.
        for (a, b, k) in [
            ("000", "111", 2),
            ("111", "100", 2),
            ("100", "000", 2),
            ("000", "001", 1),
            ("001", "011", 1),
            ("011", "000", 1),
        ] {
            c.add(Transition::new(st(&m, a), st(&m, b)), k);
        }
        let gait = Gait::from_circulation(&c, Some(st(&m, "100")), &m).unwrap();
        assert_eq!(gait.len(), 9);
        assert_eq!(gait.start(), Some(st(&m, "100")));
        assert_eq!(gait.circulation(), c);
        assert!(Gait::from_walk(gait.walk().to_vec(), &g).is_ok());
        let cycles = gait.cycles();
        let total: u32 = cycles.iter().map(|c| c.count * c.states.len() as u32).sum();
        assert_eq!(total, 9);
        assert!(cycles.iter().any(|c| c.count == 2 && c.states.len() == 3));
        let rotated = gait.starting_at(st(&m, "011")).unwrap();
        assert_eq!(rotated.circulation(), c);
        assert_eq!(rotated.start(), Some(st(&m, "011")));
    }

    #[test]
    fn disconnected_or_unbalanced_is_refused() {
        let m = Model::sma(3).unwrap();
        let mut c = Circulation::new();
        c.add(Transition::new(st(&m, "000"), st(&m, "001")), 1);
        c.add(Transition::new(st(&m, "001"), st(&m, "000")), 1);
        c.add(Transition::new(st(&m, "110"), st(&m, "111")), 1);
        assert!(matches!(
            Gait::from_circulation(&c, None, &m),
            Err(GaitError::NotBalanced(_))
        ));
        c.add(Transition::new(st(&m, "111"), st(&m, "110")), 1);
        assert_eq!(c.components().len(), 2);
        assert_eq!(
            Gait::from_circulation(&c, None, &m),
            Err(GaitError::NotConnected(2))
        );
    }

    #[test]
    fn transit_path_respects_the_graph() {
        let m = Model::sma(3).unwrap();
        let g = Graph::complete(m).with_stuck_limb(m.stuck_limb(2, 0).unwrap());
        let p = transit_path(&g, st(&m, "000"), st(&m, "101")).unwrap();
        assert_eq!(p, vec![st(&m, "000"), st(&m, "101")]);
        assert!(transit_path(&g, st(&m, "000"), st(&m, "010")).is_none());
        let mut g2 = Graph::without_transitions(m);
        for (a, b) in [("000", "001"), ("001", "011"), ("011", "111")] {
            g2.add_transition(Transition::new(st(&m, a), st(&m, b)))
                .unwrap();
        }
        assert_eq!(
            transit_path(&g2, st(&m, "000"), st(&m, "111"))
                .unwrap()
                .len(),
            4
        );
        assert!(transit_path(&g2, st(&m, "111"), st(&m, "000")).is_none());
    }

    #[test]
    fn walk_validation() {
        let m = Model::sma(2).unwrap();
        let g = Graph::complete(m).with_stuck_limb(m.stuck_limb(1, 0).unwrap());
        let w = vec![st(&m, "00"), st(&m, "01"), st(&m, "00")];
        assert_eq!(Gait::from_walk(w, &g).unwrap().len(), 2);
        let w = vec![st(&m, "00"), st(&m, "11"), st(&m, "00")];
        assert!(matches!(
            Gait::from_walk(w, &g),
            Err(GaitError::NotAllowed(_))
        ));
        let w = vec![st(&m, "00"), st(&m, "01")];
        assert!(matches!(
            Gait::from_walk(w, &g),
            Err(GaitError::NotClosed { .. })
        ));
    }
}
