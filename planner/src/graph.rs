//! Step 2, visualisation: the directed graph of allowed transitions, one node per state.
//!
//! By default every state can reach every other (n(n-1) arcs). States are removed when a limb is
//! stuck, arcs when they are impossible or (the paper's pruning, off by default, in
//! [`crate::Rewards::prune_below`]) when none of their reward components reaches a threshold.

use crate::model::{Model, ModelError, State, StuckLimb};
use petgraph::Direction;
use petgraph::graphmap::DiGraphMap;
use thiserror::Error;

/// One directed arc A_k: a transition of the robot from one state to another.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Transition {
    pub from: State,
    pub to: State,
}

impl Transition {
    pub fn new(from: State, to: State) -> Transition {
        Transition { from, to }
    }
}

/// Errors changing a graph.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum GraphError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("a transition must change state: {0} -> {0}")]
    SelfLoop(String),
    #[error("state {0} is not in the graph")]
    NoState(String),
}

/// The allowed transitions of a robot (petgraph `DiGraphMap` keyed by [`State`]).
#[derive(Debug, Clone)]
pub struct Graph {
    model: Model,
    g: DiGraphMap<State, ()>,
}

impl Graph {
    /// The fully connected graph: every state, every transition between two different states.
    pub fn complete(model: Model) -> Graph {
        let n = model.state_count();
        let mut g = DiGraphMap::with_capacity(n, model.transition_count());
        for s in model.states() {
            g.add_node(s);
        }
        for a in model.states() {
            for b in model.states() {
                if a != b {
                    g.add_edge(a, b, ());
                }
            }
        }
        Graph { model, g }
    }

    /// Every state, no transitions.
    pub fn without_transitions(model: Model) -> Graph {
        let mut g = DiGraphMap::with_capacity(model.state_count(), 0);
        for s in model.states() {
            g.add_node(s);
        }
        Graph { model, g }
    }

    pub fn model(&self) -> Model {
        self.model
    }

    /// The underlying petgraph graph, for algorithms that want it.
    pub fn petgraph(&self) -> &DiGraphMap<State, ()> {
        &self.g
    }

    pub fn contains_state(&self, s: State) -> bool {
        self.g.contains_node(s)
    }

    pub fn contains(&self, t: Transition) -> bool {
        self.g.contains_edge(t.from, t.to)
    }

    /// The remaining states in index order.
    pub fn states(&self) -> Vec<State> {
        let mut v: Vec<State> = self.g.nodes().collect();
        v.sort_unstable();
        v
    }

    /// The allowed transitions, sorted by (from, to).
    pub fn transitions(&self) -> Vec<Transition> {
        let mut v: Vec<Transition> = self
            .g
            .all_edges()
            .map(|(a, b, _)| Transition::new(a, b))
            .collect();
        v.sort_unstable();
        v
    }

    /// The states reachable from `s` in one transition, in index order.
    pub fn successors(&self, s: State) -> Vec<State> {
        let mut v: Vec<State> = if self.g.contains_node(s) {
            self.g.neighbors_directed(s, Direction::Outgoing).collect()
        } else {
            Vec::new()
        };
        v.sort_unstable();
        v
    }

    pub fn state_count(&self) -> usize {
        self.g.node_count()
    }

    pub fn transition_count(&self) -> usize {
        self.g.edge_count()
    }

    /// Allows a transition between two states that are in the graph.
    pub fn add_transition(&mut self, t: Transition) -> Result<(), GraphError> {
        if t.from == t.to {
            return Err(GraphError::SelfLoop(self.model.format_state(t.from)));
        }
        for s in [t.from, t.to] {
            if !self.g.contains_node(s) {
                return Err(GraphError::NoState(self.model.format_state(s)));
            }
        }
        self.g.add_edge(t.from, t.to, ());
        Ok(())
    }

    /// Forbids a transition; returns whether it was allowed before.
    pub fn remove_transition(&mut self, t: Transition) -> bool {
        self.g.remove_edge(t.from, t.to).is_some()
    }

    /// Removes a state with all its transitions; returns whether it was there.
    pub fn remove_state(&mut self, s: State) -> bool {
        self.g.remove_node(s)
    }

    /// Removes every state the stuck limb makes impossible (its digit differs from the stuck
    /// behaviour), as the paper's loss-of-limb experiment isolates N3, N4, N7, N8 for limb 2.
    /// Returns the number of states removed.
    pub fn apply_stuck_limb(&mut self, stuck: StuckLimb) -> usize {
        let gone: Vec<State> = self
            .g
            .nodes()
            .filter(|&s| !stuck.allows(&self.model, s))
            .collect();
        for &s in &gone {
            self.g.remove_node(s);
        }
        gone.len()
    }

    /// [`Graph::apply_stuck_limb`] by value.
    pub fn with_stuck_limb(mut self, stuck: StuckLimb) -> Graph {
        self.apply_stuck_limb(stuck);
        self
    }

    /// Keeps the transitions for which `keep` is true and removes the others (the paper's
    /// pruning by reward is [`crate::Rewards::prune_below`]). Returns the number removed.
    pub fn retain_transitions(&mut self, mut keep: impl FnMut(Transition) -> bool) -> usize {
        let gone: Vec<Transition> = self
            .transitions()
            .into_iter()
            .filter(|&t| !keep(t))
            .collect();
        for &t in &gone {
            self.g.remove_edge(t.from, t.to);
        }
        gone.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn complete_graph_has_all_transitions() {
        let m = Model::sma(3).unwrap();
        let g = Graph::complete(m);
        assert_eq!(g.state_count(), 8);
        assert_eq!(g.transition_count(), 56);
        let s0 = m.parse_state("000").unwrap();
        assert_eq!(g.successors(s0).len(), 7);
        assert!(!g.contains(Transition::new(s0, s0)));
    }

    #[test]
    fn stuck_limb_two_isolates_the_papers_nodes() {
        let m = Model::sma(3).unwrap();
        let mut g = Graph::complete(m);
        assert_eq!(g.apply_stuck_limb(m.stuck_limb(2, 0).unwrap()), 4);
        let names: Vec<String> = g.states().into_iter().map(|s| m.format_state(s)).collect();
        assert_eq!(names, ["000", "001", "100", "101"]);
        assert_eq!(g.transition_count(), 12);
        for t in g.transitions() {
            assert_eq!(m.behaviour(t.from, 2).unwrap(), 0);
            assert_eq!(m.behaviour(t.to, 2).unwrap(), 0);
        }
    }

    #[test]
    fn retain_removes_the_others() {
        let m = Model::sma(2).unwrap();
        let mut g = Graph::complete(m);
        let s0 = m.parse_state("00").unwrap();
        assert_eq!(g.retain_transitions(|t| t.from != s0), 3);
        assert_eq!(g.transition_count(), 9);
        assert!(g.successors(s0).is_empty());
    }

    #[test]
    fn add_and_remove() {
        let m = Model::sma(2).unwrap();
        let mut g = Graph::without_transitions(m);
        let a = m.parse_state("00").unwrap();
        let b = m.parse_state("11").unwrap();
        assert!(g.add_transition(Transition::new(a, a)).is_err());
        g.add_transition(Transition::new(a, b)).unwrap();
        assert!(g.contains(Transition::new(a, b)));
        assert!(g.remove_transition(Transition::new(a, b)));
        assert!(!g.remove_transition(Transition::new(a, b)));
        assert!(g.remove_state(b));
        assert!(g.add_transition(Transition::new(a, b)).is_err());
    }
}
