//! Turning the config's task into the planner's request, and the supervisor's errors. Kept
//! together and as they were, so that the task-vocabulary rewrite can be applied here.

use super::Supervisor;
use crate::config::{Bound as CfgBound, Config};
use planner::graph::Graph;
use planner::optimize::{Bound, Bounds, PlanRequest, Task, TimeBudget};

/// Errors the supervisor cannot work around.
#[derive(Debug, thiserror::Error)]
pub enum SupervisorError {
    #[error("the robot model: {0}")]
    Model(String),
    #[error("the task: {0}")]
    Task(String),
    #[error("{0}")]
    Learn(#[from] crate::learning::LearnError),
    #[error("prior rewards {path}: {message}")]
    Prior { path: String, message: String },
}

impl Supervisor {
    pub(super) fn request(&self, graph: &Graph) -> Result<PlanRequest, String> {
        let t = &self.cfg.task;
        let task = task_of(&self.cfg).map_err(|e| e.to_string())?;
        let mut req = PlanRequest::new(task, t.l_max.unwrap_or(u32::MAX));
        req.l_max = t.l_max;
        let b = |x: Option<CfgBound>| x.map_or(Bound::FREE, |b| Bound { lo: b.lo, hi: b.hi });
        req.bounds = Bounds {
            x: b(t.eps_x),
            y: b(t.eps_y),
            theta: b(t.eps_theta),
        };
        if let Some(t_max) = t.t_max {
            req.time_budget = Some(TimeBudget {
                t_max,
                times: self.times(),
            });
        }
        // Plan only over states reachable from where the robot is.
        req.start = self
            .model
            .state(self.last_state as usize)
            .ok()
            .filter(|s| graph.contains_state(*s));
        Ok(req)
    }
}

/// The config's objective as the planner's task.
pub(super) fn task_of(cfg: &Config) -> Result<Task, SupervisorError> {
    cfg.task
        .objective
        .to_string()
        .parse::<Task>()
        .map_err(|e| SupervisorError::Task(e.to_string()))
}
