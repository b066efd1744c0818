//! [`GaitProgram`]: a planner gait made ready for the loop, built (and freed) off the loop.

use crate::MAX_LIMBS;

/// Why a gait was built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GaitKind {
    /// A walk over every allowed arc, to learn the rewards.
    Explore,
    /// The optimum of the task's ILP.
    Task,
    /// A navigator's route: an open walk, walked once; the loop stands (everything cool) at its
    /// end.
    Route,
}

/// Errors building a [`GaitProgram`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProgramError {
    #[error("the gait is empty: nothing to walk")]
    Empty,
    #[error("the gait's walk is not closed")]
    NotClosed,
    #[error("a route's walk has no state")]
    NoState,
    #[error("the gait uses {0}, which the graph does not allow")]
    NotAllowed(String),
    #[error("the robot has {0} limbs; the executor drives at most {MAX_LIMBS}")]
    TooManyLimbs(usize),
}

const NONE: u16 = u16::MAX;

/// A gait ready for the real-time loop: its closed walk and, for every state, how to get onto
/// it. Built (and freed) off the real-time thread; the loop only reads it.
#[derive(Debug, Clone, PartialEq)]
pub struct GaitProgram {
    pub generation: u64,
    pub kind: GaitKind,
    limbs: usize,
    /// State indices, first = last (a gait); or an open walk (a route).
    pub(crate) walk: Vec<u16>,
    /// A route: walked once from its first state, never entered by transit or elsewhere.
    pub(crate) open: bool,
    /// For each state index: its first position on the walk, or NONE.
    walk_pos_of: Vec<u16>,
    /// For each state index off the walk: its transit path onto the walk (states after it, the
    /// last one on the walk) as `transit[off .. off + len]`; len 0 = no path (or on the walk).
    transit_off: Vec<u32>,
    transit_len: Vec<u16>,
    transit: Vec<u16>,
    /// Limbs the planner treated as stuck relaxed: they are never commanded.
    pub stuck_mask: u32,
    /// The planned reward of one period, J(L) = sum of the arcs' learned means.
    pub planned: [f64; 3],
}

impl GaitProgram {
    /// Builds the program of `gait` on `graph` (the graph the gait was planned on, with any stuck
    /// limbs removed). Transit paths are the shortest allowed ones onto the nearest walk state.
    pub fn new(
        generation: u64,
        kind: GaitKind,
        gait: &planner::gait::Gait,
        graph: &planner::graph::Graph,
        stuck_mask: u32,
        planned: [f64; 3],
    ) -> Result<GaitProgram, ProgramError> {
        let model = graph.model();
        let limbs = model.limbs();
        if limbs > MAX_LIMBS {
            return Err(ProgramError::TooManyLimbs(limbs));
        }
        let walk_states = gait.walk();
        if walk_states.len() < 2 {
            return Err(ProgramError::Empty);
        }
        if walk_states.first() != walk_states.last() {
            return Err(ProgramError::NotClosed);
        }
        for t in gait.transitions() {
            if !graph.contains(t) {
                return Err(ProgramError::NotAllowed(planner::gait::transition_name(
                    &model, t,
                )));
            }
        }
        let n = model.state_count();
        let walk: Vec<u16> = walk_states.iter().map(|s| s.index() as u16).collect();
        let mut walk_pos_of = vec![NONE; n];
        for (i, &s) in walk.iter().enumerate().take(walk.len() - 1) {
            if walk_pos_of[s as usize] == NONE {
                walk_pos_of[s as usize] = i as u16;
            }
        }
        // Multi-source BFS on the reversed graph from every walk state: next_hop[s] is the
        // successor of s one step closer to the walk.
        let mut preds: Vec<Vec<u16>> = vec![Vec::new(); n];
        for t in graph.transitions() {
            preds[t.to.index()].push(t.from.index() as u16);
        }
        let mut dist = vec![u32::MAX; n];
        let mut next_hop = vec![NONE; n];
        let mut queue = std::collections::VecDeque::new();
        for (s, &p) in walk_pos_of.iter().enumerate() {
            if p != NONE {
                dist[s] = 0;
                queue.push_back(s);
            }
        }
        while let Some(v) = queue.pop_front() {
            for &u in &preds[v] {
                let u = u as usize;
                if dist[u] == u32::MAX {
                    dist[u] = dist[v] + 1;
                    next_hop[u] = v as u16;
                    queue.push_back(u);
                }
            }
        }
        let mut transit_off = vec![0u32; n];
        let mut transit_len = vec![0u16; n];
        let mut transit = Vec::new();
        for s in 0..n {
            if dist[s] == 0 || dist[s] == u32::MAX {
                continue;
            }
            transit_off[s] = transit.len() as u32;
            let mut x = s;
            while dist[x] > 0 {
                x = next_hop[x] as usize;
                transit.push(x as u16);
            }
            transit_len[s] = (transit.len() as u32 - transit_off[s]) as u16;
        }
        Ok(GaitProgram {
            generation,
            kind,
            limbs,
            walk,
            open: false,
            walk_pos_of,
            transit_off,
            transit_len,
            transit,
            stuck_mask,
            planned,
        })
    }

    /// A route's program: `walk` (every state from the one the robot will be in when the loop
    /// adopts it, one per transition) is walked once; then the loop stands, everything cool.
    /// The loop adopts it only in `walk[0]` (else it reports `Refused`, and the navigator plans
    /// again from there).
    pub fn route(
        generation: u64,
        walk: &[planner::State],
        graph: &planner::graph::Graph,
        stuck_mask: u32,
        planned: [f64; 3],
    ) -> Result<GaitProgram, ProgramError> {
        let model = graph.model();
        let limbs = model.limbs();
        if limbs > MAX_LIMBS {
            return Err(ProgramError::TooManyLimbs(limbs));
        }
        if walk.is_empty() {
            return Err(ProgramError::NoState);
        }
        for w in walk.windows(2) {
            let t = planner::graph::Transition::new(w[0], w[1]);
            if !graph.contains(t) {
                return Err(ProgramError::NotAllowed(planner::gait::transition_name(
                    &model, t,
                )));
            }
        }
        let n = model.state_count();
        Ok(GaitProgram {
            generation,
            kind: GaitKind::Route,
            limbs,
            walk: walk.iter().map(|s| s.index() as u16).collect(),
            open: true,
            walk_pos_of: vec![NONE; n],
            transit_off: vec![0; n],
            transit_len: vec![0; n],
            transit: Vec::new(),
            stuck_mask,
            planned,
        })
    }

    /// A stop: adopted in whatever state the loop is at its next transition boundary, where it
    /// then stands, everything cool (so the limbs relax: the robot comes to rest in the relaxed
    /// state). `stuck_mask`: the limbs already known faulty, whose fault the loop must not report
    /// again on adopting it (with 0, every stop re-reported a faulty limb, and the navigator,
    /// which stops on every fault, stopped again: a fault storm at the supervisor's poll rate).
    pub fn stop(
        generation: u64,
        limbs: usize,
        stuck_mask: u32,
    ) -> Result<GaitProgram, ProgramError> {
        if limbs > MAX_LIMBS {
            return Err(ProgramError::TooManyLimbs(limbs));
        }
        Ok(GaitProgram {
            generation,
            kind: GaitKind::Route,
            limbs,
            walk: Vec::new(),
            open: true,
            walk_pos_of: Vec::new(),
            transit_off: Vec::new(),
            transit_len: Vec::new(),
            transit: Vec::new(),
            stuck_mask,
            planned: [0.0; 3],
        })
    }

    /// Whether this is a route (an open walk, walked once).
    pub fn is_route(&self) -> bool {
        self.open
    }

    /// The closed walk as state indices (first = last); a route's open walk.
    pub fn walk(&self) -> &[u16] {
        &self.walk
    }

    /// Transitions per period (a route's: all of them).
    pub fn period_len(&self) -> usize {
        self.walk.len().saturating_sub(1)
    }

    /// The transit path from state `s` onto the walk (excluding s); empty if s is on the walk or
    /// cannot reach it.
    pub fn transit_from(&self, s: u16) -> &[u16] {
        let i = s as usize;
        match (self.transit_off.get(i), self.transit_len.get(i)) {
            (Some(&o), Some(&l)) => &self.transit[o as usize..o as usize + l as usize],
            _ => &[],
        }
    }

    pub(crate) fn pos_on_walk(&self, s: u16) -> Option<usize> {
        match self.walk_pos_of.get(s as usize) {
            Some(&p) if p != NONE => Some(p as usize),
            _ => None,
        }
    }
}
