//! The exact planar motion of a walk (the paper's future work).
//!
//! A reward [dx, dy, dtheta] is measured in the robot's body frame at the transition's start. The
//! paper's J(L) adds the rewards of a walk as vectors, which is exact only while the heading does
//! not change. Composed in SE(2) instead, each transition's displacement turns with the robot:
//!
//! ```text
//! x' = x + cos(theta) dx - sin(theta) dy
//! y' = y + sin(theta) dx + cos(theta) dy
//! theta' = theta + dtheta            (dtheta in degrees in the tables, radians here)
//! ```
//!
//! so every prefix of a walk, and a whole gait period, has an exact motion. A navigator composes
//! gait periods with these; J(L) remains what the gait ILP optimises.

use crate::gait::Gait;
use crate::graph::Transition;
use crate::model::State;
use crate::rewards::{Reward, Rewards};
use thiserror::Error;

/// A pose in the plane: position in the rewards' length unit, heading in radians.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

impl Pose2 {
    pub const ORIGIN: Pose2 = Pose2 {
        x: 0.0,
        y: 0.0,
        theta: 0.0,
    };

    pub fn new(x: f64, y: f64, theta: f64) -> Pose2 {
        Pose2 { x, y, theta }
    }

    /// The pose after one transition whose body-frame reward is `r` (dtheta in degrees).
    pub fn then(self, r: Reward) -> Pose2 {
        let (s, c) = self.theta.sin_cos();
        Pose2 {
            x: self.x + c * r.dx - s * r.dy,
            y: self.y + s * r.dx + c * r.dy,
            theta: self.theta + r.dtheta.to_radians(),
        }
    }

    /// `self` followed by the relative motion `m` (expressed in `self`'s frame): the SE(2)
    /// product.
    pub fn compose(self, m: Pose2) -> Pose2 {
        let (s, c) = self.theta.sin_cos();
        Pose2 {
            x: self.x + c * m.x - s * m.y,
            y: self.y + s * m.x + c * m.y,
            theta: self.theta + m.theta,
        }
    }

    /// The distance between the positions.
    pub fn distance(self, o: Pose2) -> f64 {
        (self.x - o.x).hypot(self.y - o.y)
    }

    /// The heading in degrees, wrapped to (-180, 180].
    pub fn heading_deg(self) -> f64 {
        wrap_deg(self.theta.to_degrees())
    }

    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.theta.is_finite()
    }
}

/// An angle in degrees wrapped to (-180, 180].
pub fn wrap_deg(a: f64) -> f64 {
    let w = a.rem_euclid(360.0);
    if w > 180.0 { w - 360.0 } else { w }
}

/// A transition of the walk has no reward in the table.
#[derive(Debug, Clone, Error, PartialEq)]
#[error("transition {from} -> {to} has no reward")]
pub struct MissingReward {
    pub from: String,
    pub to: String,
}

/// The exact motion of a walk from its first state: the pose (relative to the start) after each
/// transition, and J(L), the linear sum the gait ILP uses, for comparison.
#[derive(Debug, Clone, PartialEq)]
pub struct WalkMotion {
    /// `poses[k]` is the pose after the first k + 1 transitions.
    pub poses: Vec<Pose2>,
    /// The plain sum of the rewards (the paper's J(L)).
    pub linear: Reward,
}

impl WalkMotion {
    /// The motion of the transitions of `walk` (consecutive states), composed exactly.
    pub fn of_walk(walk: &[State], rewards: &Rewards) -> Result<WalkMotion, MissingReward> {
        let model = rewards.model();
        let mut pose = Pose2::ORIGIN;
        let mut linear = Reward::default();
        let mut poses = Vec::with_capacity(walk.len().saturating_sub(1));
        for w in walk.windows(2) {
            let t = Transition {
                from: w[0],
                to: w[1],
            };
            let r = rewards.mean(t).ok_or_else(|| MissingReward {
                from: model.format_state(t.from),
                to: model.format_state(t.to),
            })?;
            pose = pose.then(r);
            linear += r;
            poses.push(pose);
        }
        Ok(WalkMotion { poses, linear })
    }

    /// The motion of one period of a gait (its closed walk).
    pub fn of_gait(gait: &Gait, rewards: &Rewards) -> Result<WalkMotion, MissingReward> {
        WalkMotion::of_walk(gait.walk(), rewards)
    }

    /// Where the whole walk ends, relative to its start.
    pub fn end(&self) -> Pose2 {
        self.poses.last().copied().unwrap_or(Pose2::ORIGIN)
    }

    /// How far the exact end is from the linear sum's: the error J(L) makes for this walk.
    pub fn linear_error(&self) -> f64 {
        let e = self.end();
        (e.x - self.linear.dx).hypot(e.y - self.linear.dy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Model;
    use proptest::prelude::*;

    fn two_state_rewards(r: Reward, back: Reward) -> (Rewards, Vec<State>) {
        let m = Model::sma(1).unwrap();
        let (a, b) = (m.state(0).unwrap(), m.state(1).unwrap());
        let mut rw = Rewards::new(m);
        rw.set(
            Transition { from: a, to: b },
            crate::rewards::ArcStats::from_mean(r, 1),
        )
        .unwrap();
        rw.set(
            Transition { from: b, to: a },
            crate::rewards::ArcStats::from_mean(back, 1),
        )
        .unwrap();
        (rw, vec![a, b, a])
    }

    #[test]
    fn without_rotation_the_exact_motion_is_the_linear_sum() {
        let (rw, walk) = two_state_rewards(Reward::new(1.0, 0.5, 0.0), Reward::new(2.0, -0.5, 0.0));
        let m = WalkMotion::of_walk(&walk, &rw).unwrap();
        assert_eq!(m.end(), Pose2::new(3.0, 0.0, 0.0));
        assert!(m.linear_error() < 1e-12);
    }

    #[test]
    fn a_quarter_turn_turns_the_next_step() {
        // Turn 90 degrees on the spot, then step 1 forward: the step goes along +y.
        let (rw, walk) = two_state_rewards(Reward::new(0.0, 0.0, 90.0), Reward::new(1.0, 0.0, 0.0));
        let m = WalkMotion::of_walk(&walk, &rw).unwrap();
        let e = m.end();
        assert!(e.x.abs() < 1e-12 && (e.y - 1.0).abs() < 1e-12, "{e:?}");
        assert!((e.heading_deg() - 90.0).abs() < 1e-9);
        // J(L) says (1, 0): one unit off.
        assert!((m.linear_error() - 2f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn a_missing_reward_is_named() {
        let m = Model::sma(1).unwrap();
        let rw = Rewards::new(m);
        let walk = [m.state(0).unwrap(), m.state(1).unwrap()];
        let e = WalkMotion::of_walk(&walk, &rw).unwrap_err();
        assert_eq!(e.to_string(), "transition 0 -> 1 has no reward");
    }

    proptest! {
        /// Composing transitions one by one equals composing the two halves' relative motions:
        /// the motion of a walk is a product in SE(2), so periods and prefixes can be chained.
        #[test]
        fn motion_is_a_group_product(
            steps in prop::collection::vec((-5.0f64..5.0, -5.0f64..5.0, -180.0f64..180.0), 1..12),
            split in 0usize..12,
        ) {
            let split = split.min(steps.len());
            let one_by_one = steps.iter().fold(Pose2::ORIGIN, |p, &(x, y, t)| {
                p.then(Reward::new(x, y, t))
            });
            let first = steps[..split].iter().fold(Pose2::ORIGIN, |p, &(x, y, t)| {
                p.then(Reward::new(x, y, t))
            });
            let second = steps[split..].iter().fold(Pose2::ORIGIN, |p, &(x, y, t)| {
                p.then(Reward::new(x, y, t))
            });
            let chained = first.compose(second);
            prop_assert!(one_by_one.distance(chained) < 1e-9);
            prop_assert!((one_by_one.theta - chained.theta).abs() < 1e-9);
        }

        /// A step never moves the robot further than its length, whatever the heading.
        #[test]
        fn a_step_moves_by_its_length(
            (x, y, t) in (-5.0f64..5.0, -5.0f64..5.0, -180.0f64..180.0),
            heading in -10.0f64..10.0,
        ) {
            let p = Pose2::new(1.0, -2.0, heading);
            let q = p.then(Reward::new(x, y, t));
            prop_assert!((p.distance(q) - x.hypot(y)).abs() < 1e-9);
        }
    }
}
