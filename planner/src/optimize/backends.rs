//! The round's ILP in solver-neutral form and the solvers that take it: microlp driven
//! directly, microlp through good_lp, HiGHS through good_lp.

use super::request::*;

/// A linear expression over the ILP's columns.
pub(crate) type Lin = Vec<(usize, f64)>;

#[derive(Clone, Copy)]
pub(crate) struct Col {
    pub(crate) lo: f64,
    pub(crate) hi: f64,
    pub(crate) integer: bool,
}

#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum Op {
    Le,
    Ge,
    Eq,
}

pub(crate) struct Row {
    pub(crate) lin: Lin,
    pub(crate) op: Op,
    pub(crate) rhs: f64,
}

/// The ILP of one round in solver-neutral form, so that microlp can be driven directly (its
/// pruning tolerance is not reachable through good_lp, its statistics only through
/// `MicroLpSolution::into_inner`) and through good_lp, and HiGHS through good_lp.
pub(crate) struct Ilp {
    pub(crate) cols: Vec<Col>,
    pub(crate) rows: Vec<Row>,
    pub(crate) objective: Lin,
    pub(crate) maximise: bool,
    pub(crate) initial: Vec<(usize, f64)>,
    /// Every feasible objective value is an integer multiple of this (when known), so the
    /// search may drop any node that cannot beat the incumbent by a whole step.
    pub(crate) resolution: Option<f64>,
    /// A bound on |objective| over all feasible solutions (to turn the step into the solver's
    /// relative pruning tolerance).
    pub(crate) magnitude: f64,
}

impl Ilp {
    pub(crate) fn col(&mut self, lo: f64, hi: f64, integer: bool) -> usize {
        self.cols.push(Col { lo, hi, integer });
        self.cols.len() - 1
    }
    pub(crate) fn row(&mut self, lin: Lin, op: Op, rhs: f64) {
        self.rows.push(Row { lin, op, rhs });
    }
}

/// Column values, whether proven optimal, and the proven bound on the objective.
pub(crate) type Solved = (Vec<f64>, bool, Option<f64>);

pub(crate) fn run_microlp(ilp: &Ilp, limit: f64) -> Result<Solved, PlanError> {
    use microlp::{ComparisonOp, LinearExpr, OptimizationDirection, Problem, SolveOutcome};
    let mut p = Problem::new(if ilp.maximise {
        OptimizationDirection::Maximize
    } else {
        OptimizationDirection::Minimize
    });
    let mut obj = vec![0.0; ilp.cols.len()];
    for &(c, k) in &ilp.objective {
        obj[c] += k;
    }
    let vars: Vec<microlp::Variable> = ilp
        .cols
        .iter()
        .zip(&obj)
        .map(|(c, &k)| {
            if c.integer {
                let clamp = |v: f64| v.clamp(i32::MIN as f64, i32::MAX as f64) as i32;
                p.add_integer_var(k, (clamp(c.lo.ceil()), clamp(c.hi.floor())))
            } else {
                p.add_var(k, (c.lo, c.hi))
            }
        })
        .collect();
    for r in &ilp.rows {
        let mut e = LinearExpr::empty();
        for &(c, k) in &r.lin {
            e.add(vars[c], k);
        }
        let op = match r.op {
            Op::Le => ComparisonOp::Le,
            Op::Ge => ComparisonOp::Ge,
            Op::Eq => ComparisonOp::Eq,
        };
        p.add_constraint(e, op, r.rhs);
    }
    let mut opts = microlp::SolveOptions::default();
    opts.time_limit = Some(std::time::Duration::from_secs_f64(limit.max(0.0)));
    if !ilp.initial.is_empty() {
        opts.warm_start = Some(ilp.initial.iter().map(|&(c, v)| (vars[c], v)).collect());
    }
    // No gait's value lies strictly between two multiples of the step, so a node whose bound
    // does not beat the incumbent by (almost) a whole step holds nothing better: microlp's
    // relative pruning tolerance, scaled so that it stays below one step for every possible
    // incumbent (|incumbent| <= magnitude).
    if let Some(q) = ilp.resolution {
        opts.tolerances.prune_epsilon = 0.9 * q / ilp.magnitude.max(1.0);
    }
    // Bounded inputs keep microlp's numerics sane; should it still panic on some input, that is
    // a solver error for this plan, not the caller's thread gone (the daemon plans in its
    // supervisor thread).
    let solved = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| p.solve_with(opts)))
        .map_err(|_| PlanError::Solver("microlp panicked on this problem".into()))?;
    let sol = match solved {
        Ok(SolveOutcome::Solution(s)) => s,
        Ok(SolveOutcome::Interrupted(_)) => return Err(PlanError::NoSolutionInTime(limit)),
        Err(microlp::Error::Infeasible) => return Err(PlanError::Infeasible),
        Err(microlp::Error::Unbounded) => {
            return Err(PlanError::BadRequest("the objective is unbounded".into()));
        }
        Err(e) => return Err(PlanError::Solver(e.to_string())),
    };
    let optimal = matches!(sol.status(), microlp::SolutionStatus::Optimal);
    let values = vars.iter().map(|&v| sol.var_value(v)).collect();
    Ok((values, optimal, sol.stats().best_bound))
}

/// The round's ILP as a good_lp problem: the variables in column order, the objective, and
/// the rows as constraints (each backend adds them to its own model).
pub(crate) fn good_lp_problem(
    ilp: &Ilp,
) -> (
    good_lp::variable::UnsolvedProblem,
    Vec<good_lp::Variable>,
    Vec<good_lp::Constraint>,
) {
    use good_lp::{Expression, ProblemVariables, variable};
    let mut pv = ProblemVariables::new();
    let vars: Vec<good_lp::Variable> = ilp
        .cols
        .iter()
        .map(|c| {
            let v = variable().min(c.lo).max(c.hi);
            pv.add(if c.integer { v.integer() } else { v })
        })
        .collect();
    let expr = |lin: &Lin| {
        let mut e = Expression::with_capacity(lin.len());
        for &(c, k) in lin {
            e.add_mul(k, vars[c]);
        }
        e
    };
    let objective = expr(&ilp.objective);
    let problem = if ilp.maximise {
        pv.maximise(objective)
    } else {
        pv.minimise(objective)
    };
    let rows = ilp
        .rows
        .iter()
        .map(|r| {
            let e = expr(&r.lin);
            match r.op {
                Op::Le => e.leq(r.rhs),
                Op::Ge => e.geq(r.rhs),
                Op::Eq => e.eq(r.rhs),
            }
        })
        .collect();
    (problem, vars, rows)
}

/// microlp through good_lp: the same ILP and the same exact optimality (good_lp asks microlp
/// for a zero MIP gap), but with microlp's default pruning tolerance (1e-9 relative), since
/// good_lp has no way to pass the step-wide one `run_microlp` sets: the search explores the
/// nodes that could only tie the incumbent, which makes it slower, never different in value.
pub(crate) fn run_good_lp_microlp(ilp: &Ilp, limit: f64) -> Result<Solved, PlanError> {
    use good_lp::{
        ResolutionError, Solution, SolutionStatus, SolverModel, WithInitialSolution, WithTimeLimit,
    };
    let (problem, vars, rows) = good_lp_problem(ilp);
    let mut model = problem
        .using(good_lp::microlp)
        .with_time_limit(limit.max(0.0));
    if !ilp.initial.is_empty() {
        model = model.with_initial_solution(ilp.initial.iter().map(|&(c, v)| (vars[c], v)));
    }
    for r in rows {
        model = model.with(r);
    }
    let sol = model.solve().map_err(|e| match e {
        ResolutionError::Infeasible => PlanError::Infeasible,
        ResolutionError::Unbounded => PlanError::BadRequest("the objective is unbounded".into()),
        // good_lp's words for microlp's interrupted outcome: no feasible gait before the limit.
        ResolutionError::Other(s) if s.contains("Time limit") => PlanError::NoSolutionInTime(limit),
        other => PlanError::Solver(other.to_string()),
    })?;
    // good_lp maps microlp's termination: ProvenOptimal -> Optimal; time (or node) limit with
    // an incumbent -> TimeLimit, which is "not proven optimal". (GapLimit cannot happen with
    // the zero gap.)
    let optimal = matches!(sol.status(), SolutionStatus::Optimal);
    let values = vars.iter().map(|&v| sol.value(v)).collect();
    // good_lp's own Solution has no bound; its escape hatch to microlp's solution does.
    let bound = sol.into_inner().stats().best_bound;
    Ok((values, optimal, bound))
}

#[cfg(feature = "highs")]
pub(crate) fn run_highs(ilp: &Ilp, limit: f64) -> Result<Solved, PlanError> {
    use good_lp::{
        ResolutionError, Solution, SolutionStatus, SolverModel, WithInitialSolution, WithTimeLimit,
    };
    let (problem, vars, rows) = good_lp_problem(ilp);
    // Exact optimality, as with microlp (HiGHS stops at a 0.01% relative gap by default).
    let mut model = problem
        .using(good_lp::highs)
        .set_threads(1)
        .set_mip_rel_gap(0.0)
        .map_err(|e| PlanError::Solver(e.to_string()))?
        .with_time_limit(limit.max(1e-3));
    if !ilp.initial.is_empty() {
        model = model.with_initial_solution(ilp.initial.iter().map(|&(c, v)| (vars[c], v)));
    }
    for r in rows {
        model = model.with(r);
    }
    let sol = model.solve().map_err(|e| match e {
        ResolutionError::Infeasible => PlanError::Infeasible,
        ResolutionError::Unbounded => PlanError::BadRequest("the objective is unbounded".into()),
        ResolutionError::Other(s) if s.contains("Time limit") => PlanError::NoSolutionInTime(limit),
        // What good_lp makes of HiGHS stopping at its time limit before any solution.
        other if other.to_string().contains("NoSolutionFound") => {
            PlanError::NoSolutionInTime(limit)
        }
        other => PlanError::Solver(other.to_string()),
    })?;
    // good_lp calls HiGHS's "optimal" GapLimit when any gap remains; with the relative gap set
    // to 0 that is only HiGHS's absolute tolerance (1e-6).
    let optimal = matches!(
        sol.status(),
        SolutionStatus::Optimal | SolutionStatus::GapLimit
    );
    Ok((vars.iter().map(|&v| sol.value(v)).collect(), optimal, None))
}

#[cfg(not(feature = "highs"))]
pub(crate) fn run_highs(_: &Ilp, _: f64) -> Result<Solved, PlanError> {
    Err(PlanError::BadRequest(
        "this build has no HiGHS: rebuild the planner with the `highs` feature".into(),
    ))
}
