//! Step 1 of the paper, discretisation: m limbs with b behaviours each give n = b^m states.
//!
//! A state is written as a digit string, one digit per limb, limb 1 leftmost (the most significant
//! digit). The paper numbers its nodes N_i = dec2bin(i-1), so a state's index is i-1: `000` is
//! index 0 (N1), `111` is index 7 (N8).

use thiserror::Error;

/// The largest number of states a model may have: 1024 is 2^10 (ten SMA limbs). The reward
/// matrix is n x n, and the complete graph already has about a million transitions.
pub const MAX_STATES: usize = 1024;

/// Errors building a model or reading a state.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ModelError {
    #[error("a robot needs at least one limb")]
    NoLimbs,
    #[error("a limb needs 2 to 10 behaviours (digits 0-9), not {0}")]
    Behaviours(usize),
    #[error("{behaviours}^{limbs} states is more than the {MAX_STATES} supported")]
    TooManyStates { limbs: usize, behaviours: usize },
    #[error("state `{text}` has {found} digits; this robot has {limbs} limbs")]
    WrongWidth {
        text: String,
        found: usize,
        limbs: usize,
    },
    #[error("state `{text}`: limb {limb} has `{digit}`, not a behaviour 0..{max}")]
    BadDigit {
        text: String,
        limb: usize,
        digit: char,
        max: u8,
    },
    #[error("state index {index} is out of range (the robot has {states} states)")]
    StateIndex { index: usize, states: usize },
    #[error("limb {limb} does not exist (the robot has limbs 1..{limbs})")]
    Limb { limb: usize, limbs: usize },
    #[error("behaviour {behaviour} does not exist (limbs have behaviours 0..{max})")]
    Behaviour { behaviour: u8, max: u8 },
}

/// One robot state: the behaviours of all limbs, as the index i-1 of the paper's node N_i.
///
/// A `State` is only meaningful together with its [`Model`]; use [`Model::parse_state`] and
/// [`Model::format_state`] to convert from and to digit strings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct State(u16);

impl State {
    /// The state's index, 0..n (the paper's node number minus one).
    pub fn index(self) -> usize {
        self.0 as usize
    }

    /// The paper's node number i of N_i (1-based).
    pub fn node_number(self) -> usize {
        self.0 as usize + 1
    }

    /// A state from an index that is already known to be in range.
    pub(crate) fn from_index_unchecked(index: usize) -> State {
        debug_assert!(index < MAX_STATES);
        State(index as u16)
    }
}

/// The robot's discretisation: `limbs` (m) limbs with `behaviours` (b) behaviours each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Model {
    limbs: u8,
    behaviours: u8,
    states: u16,
}

impl Model {
    /// A model of `limbs` limbs with `behaviours` behaviours each (2..=10, so digits are 0-9).
    pub fn new(limbs: usize, behaviours: usize) -> Result<Model, ModelError> {
        if limbs == 0 {
            return Err(ModelError::NoLimbs);
        }
        if !(2..=10).contains(&behaviours) {
            return Err(ModelError::Behaviours(behaviours));
        }
        let mut states: usize = 1;
        for _ in 0..limbs {
            states = states.saturating_mul(behaviours);
            if states > MAX_STATES {
                return Err(ModelError::TooManyStates { limbs, behaviours });
            }
        }
        Ok(Model {
            limbs: limbs as u8,
            behaviours: behaviours as u8,
            states: states as u16,
        })
    }

    /// A robot of SMA limbs: two behaviours each, relaxed (0) and activated (1).
    pub fn sma(limbs: usize) -> Result<Model, ModelError> {
        Model::new(limbs, 2)
    }

    /// m, the number of limbs.
    pub fn limbs(&self) -> usize {
        self.limbs as usize
    }

    /// b, the number of behaviours of each limb.
    pub fn behaviours(&self) -> usize {
        self.behaviours as usize
    }

    /// n = b^m, the number of states.
    pub fn state_count(&self) -> usize {
        self.states as usize
    }

    /// n(n-1), the number of transitions of the fully connected graph.
    pub fn transition_count(&self) -> usize {
        let n = self.state_count();
        n * (n - 1)
    }

    /// All states in index order (N1, N2, ...).
    pub fn states(&self) -> impl Iterator<Item = State> + use<> {
        (0..self.state_count()).map(State::from_index_unchecked)
    }

    /// The state with index `index` (0-based: N_{index+1}).
    pub fn state(&self, index: usize) -> Result<State, ModelError> {
        if index < self.state_count() {
            Ok(State::from_index_unchecked(index))
        } else {
            Err(ModelError::StateIndex {
                index,
                states: self.state_count(),
            })
        }
    }

    /// Whether `state` belongs to this model.
    pub fn contains(&self, state: State) -> bool {
        state.index() < self.state_count()
    }

    /// Reads a digit string such as `"010"`, limb 1 leftmost.
    pub fn parse_state(&self, text: &str) -> Result<State, ModelError> {
        let found = text.chars().count();
        if found != self.limbs() {
            return Err(ModelError::WrongWidth {
                text: text.to_string(),
                found,
                limbs: self.limbs(),
            });
        }
        let mut index = 0usize;
        for (k, c) in text.chars().enumerate() {
            let digit = c
                .to_digit(10)
                .filter(|&d| (d as usize) < self.behaviours())
                .ok_or_else(|| ModelError::BadDigit {
                    text: text.to_string(),
                    limb: k + 1,
                    digit: c,
                    max: self.behaviours - 1,
                })?;
            index = index * self.behaviours() + digit as usize;
        }
        Ok(State::from_index_unchecked(index))
    }

    /// The digit string of `state`, limb 1 leftmost.
    pub fn format_state(&self, state: State) -> String {
        (1..=self.limbs())
            .map(|limb| char::from_digit(self.digit(state, limb) as u32, 10).unwrap_or('?'))
            .collect()
    }

    /// The behaviour of `limb` (1-based) in `state`; no range checks (callers check the limb).
    fn digit(&self, state: State, limb: usize) -> u8 {
        let place = self.limbs() - limb;
        let b = self.behaviours();
        ((state.index() / b.pow(place as u32)) % b) as u8
    }

    /// The behaviour of `limb` (1-based, limb 1 is the leftmost digit) in `state`.
    pub fn behaviour(&self, state: State, limb: usize) -> Result<u8, ModelError> {
        self.check_limb(limb)?;
        Ok(self.digit(state, limb))
    }

    /// `state` with `limb` switched to `behaviour`.
    pub fn with_behaviour(
        &self,
        state: State,
        limb: usize,
        behaviour: u8,
    ) -> Result<State, ModelError> {
        self.check_limb(limb)?;
        self.check_behaviour(behaviour)?;
        let place = self.behaviours().pow((self.limbs() - limb) as u32);
        let old = self.digit(state, limb) as usize;
        let index = state.index() - old * place + behaviour as usize * place;
        Ok(State::from_index_unchecked(index))
    }

    /// A limb stuck at one behaviour (a failed SMA limb is stuck relaxed, behaviour 0).
    pub fn stuck_limb(&self, limb: usize, behaviour: u8) -> Result<StuckLimb, ModelError> {
        self.check_limb(limb)?;
        self.check_behaviour(behaviour)?;
        Ok(StuckLimb { limb, behaviour })
    }

    fn check_limb(&self, limb: usize) -> Result<(), ModelError> {
        if (1..=self.limbs()).contains(&limb) {
            Ok(())
        } else {
            Err(ModelError::Limb {
                limb,
                limbs: self.limbs(),
            })
        }
    }

    fn check_behaviour(&self, behaviour: u8) -> Result<(), ModelError> {
        if behaviour < self.behaviours {
            Ok(())
        } else {
            Err(ModelError::Behaviour {
                behaviour,
                max: self.behaviours - 1,
            })
        }
    }
}

/// A limb that no longer changes behaviour: every state where its digit differs is unreachable.
/// Build one with [`Model::stuck_limb`], which checks the limb and behaviour exist.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct StuckLimb {
    limb: usize,
    behaviour: u8,
}

impl StuckLimb {
    /// The stuck limb, 1-based.
    pub fn limb(&self) -> usize {
        self.limb
    }

    /// The behaviour it is stuck at.
    pub fn behaviour(&self) -> u8 {
        self.behaviour
    }

    /// Whether the robot can still be in `state` with this limb stuck.
    pub fn allows(&self, model: &Model, state: State) -> bool {
        model.behaviour(state, self.limb).ok() == Some(self.behaviour)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_numbering_limb_one_leftmost() {
        let m = Model::sma(3).unwrap();
        assert_eq!(m.state_count(), 8);
        assert_eq!(m.transition_count(), 56);
        let s = m.parse_state("100").unwrap();
        assert_eq!(s.index(), 4);
        assert_eq!(s.node_number(), 5); // N5 = dec2bin(4)
        assert_eq!(m.behaviour(s, 1).unwrap(), 1);
        assert_eq!(m.behaviour(s, 3).unwrap(), 0);
        for st in m.states() {
            assert_eq!(m.parse_state(&m.format_state(st)).unwrap(), st);
        }
        assert_eq!(m.format_state(m.state(6).unwrap()), "110");
    }

    #[test]
    fn more_than_two_behaviours() {
        let m = Model::new(2, 3).unwrap();
        assert_eq!(m.state_count(), 9);
        let s = m.parse_state("21").unwrap();
        assert_eq!(s.index(), 7);
        assert_eq!(m.format_state(m.with_behaviour(s, 2, 0).unwrap()), "20");
        assert!(matches!(
            m.parse_state("23"),
            Err(ModelError::BadDigit { limb: 2, .. })
        ));
    }

    #[test]
    fn bad_states_are_errors() {
        let m = Model::sma(3).unwrap();
        assert!(matches!(
            m.parse_state("0101"),
            Err(ModelError::WrongWidth { found: 4, .. })
        ));
        assert!(matches!(
            m.parse_state("0a1"),
            Err(ModelError::BadDigit { limb: 2, .. })
        ));
        assert!(m.parse_state("").is_err());
        assert!(m.stuck_limb(4, 0).is_err());
        assert!(m.stuck_limb(1, 2).is_err());
        assert!(Model::new(11, 2).is_err());
        assert!(Model::new(10, 2).is_ok());
        assert!(Model::new(0, 2).is_err());
        assert!(Model::new(2, 11).is_err());
    }

    #[test]
    fn stuck_limb_allows_only_its_behaviour() {
        let m = Model::sma(3).unwrap();
        let stuck = m.stuck_limb(2, 0).unwrap();
        let allowed: Vec<String> = m
            .states()
            .filter(|&s| stuck.allows(&m, s))
            .map(|s| m.format_state(s))
            .collect();
        assert_eq!(allowed, ["000", "001", "100", "101"]);
    }
}
