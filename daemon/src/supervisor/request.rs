//! The task as the planner's request, and the supervisor's errors.

use super::Supervisor;
use planner::graph::Graph;
use planner::optimize::PlanRequest;

/// Errors the supervisor cannot work around.
#[derive(Debug, thiserror::Error)]
pub enum SupervisorError {
    #[error("the robot model: {0}")]
    Model(#[source] planner::ModelError),
    #[error("the task: {0}")]
    Task(#[source] planner::TaskError),
    #[error("{0}")]
    Learn(#[from] super::learning::LearnError),
    /// The prior table cannot be read, parsed or learned from.
    #[error("prior rewards {path}: {source}")]
    Prior {
        path: String,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

/// Why a task change (from the control socket) was refused; the robot keeps its task.
#[derive(Debug, thiserror::Error)]
pub enum TaskChangeError {
    /// The planner's validation refused it (the control socket checks this before already).
    #[error(transparent)]
    Invalid(planner::TaskError),
    /// Planning it failed (infeasible, standing still, ...): the status's reason.
    #[error("{0}")]
    NotPlanned(String),
}

impl Supervisor {
    /// The task as the planner's request: [`PlanRequest::for_task`] (the times only for a t_max
    /// budget), planned only over the states reachable from where the robot is.
    pub(super) fn request(&self, graph: &Graph) -> Result<PlanRequest, planner::TaskError> {
        let task = &self.cfg.task;
        let mut req = PlanRequest::for_task(task, task.t_max.map(|_| self.times()))?;
        req.start = self
            .model
            .state(self.last_state as usize)
            .ok()
            .filter(|s| graph.contains_state(*s));
        Ok(req)
    }
}
