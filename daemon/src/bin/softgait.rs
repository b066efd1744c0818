//! `softgait`, the command line. `softgait plan` plans a gait offline from a reward table;
//! later subcommands talk to the running daemon.

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use planner::render;
use planner::{
    Backend, CycleBounds, Formulation, Graph, Model, Objective, Plan, PlanError, PlanRequest,
    Rewards, Task, TransitionTimes,
};
use serde_json::json;
use softgait::cli_control::CliError;
use softgait::cli_exit::{Coded, Exit};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser)]
#[command(
    name = "softgait",
    version,
    about = "Plan and control soft-robot gaits"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Plan an optimal gait from a reward table (the paper's ILP), offline.
    Plan(Box<PlanArgs>),
    /// Plan a route to a goal on a table with obstacles, over gait periods, offline.
    Route(Box<RouteArgs>),
    Record(Box<softgait::record::RecordArgs>),
    /// Subcommands that talk to the running daemon (softgait::cli_control).
    #[command(flatten)]
    Control(softgait::cli_control::ControlCommand),
    /// Print softgait's man page or a shell's completions (the README's install steps).
    Generate {
        /// man (roff, softgait(1)), complete-bash, complete-zsh or complete-fish.
        #[arg(value_enum)]
        what: Generated,
        /// With man: write softgait.1 and a page per subcommand (softgait-plan.1, ...) into
        /// this directory instead of softgait.1 on stdout.
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
    },
}

/// What `softgait generate` prints.
#[derive(Clone, Copy, clap::ValueEnum)]
enum Generated {
    Man,
    CompleteBash,
    CompleteZsh,
    CompleteFish,
}

#[derive(Args)]
struct PlanArgs {
    /// Reward table, CSV with the header from,to,dx,dy,dtheta.
    #[arg(long, value_name = "FILE")]
    rewards: PathBuf,
    /// The component of J to maximise (+) or minimise (-); `--task` is the old name.
    #[arg(
        long,
        alias = "task",
        allow_hyphen_values = true,
        value_parser = softgait::cli_control::objective_values()
    )]
    objective: Objective,
    /// Most transitions in one period of the gait, len(L) <= l_max.
    #[arg(long, value_name = "N")]
    l_max: Option<u32>,
    /// Bound on J^x: E for [-E, E], or LO..HI.
    #[arg(long, value_name = "E", allow_hyphen_values = true)]
    eps_x: Option<String>,
    /// Bound on J^y: E for [-E, E], or LO..HI.
    #[arg(long, value_name = "E", allow_hyphen_values = true)]
    eps_y: Option<String>,
    /// Bound on J^theta: E for [-E, E], or LO..HI.
    #[arg(long, value_name = "E", allow_hyphen_values = true)]
    eps_theta: Option<String>,
    /// Limb K (1 = leftmost digit) is stuck relaxed (0): its other states are removed.
    #[arg(long, value_name = "K")]
    fail_limb: Option<usize>,
    /// Use only simple cycles of MIN..MAX transitions (implies --formulation cycles).
    #[arg(long, value_name = "MIN..MAX")]
    cycle_len: Option<String>,
    /// search (exact search over closed walks, the default), flow (the ILP with an integer
    /// flow per arc) or cycles (the paper's ILP, per simple cycle).
    #[arg(long, value_parser = formulation_values())]
    formulation: Option<Formulation>,
    /// Most seconds in one period, t(L) <= t_max, with per-transition times from --times.
    #[arg(long, value_name = "T", requires = "times")]
    t_max: Option<f64>,
    /// Transition times, CSV with the header from,to,seconds.
    #[arg(long, value_name = "FILE", requires = "t_max")]
    times: Option<PathBuf>,
    /// The state the robot is in: the walk starts there (or a transit path leads to the gait).
    #[arg(long, value_name = "STATE")]
    from: Option<String>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    /// Write the state graph with the gait highlighted, and the gait strip, as SVG.
    #[arg(long, value_name = "FILE")]
    svg: Option<PathBuf>,
    /// Write the state graph with the gait highlighted as Graphviz DOT.
    #[arg(long, value_name = "FILE")]
    dot: Option<PathBuf>,
    /// Behaviours per limb (2 for SMA limbs: relaxed 0, activated 1).
    #[arg(long, default_value_t = 2, value_name = "B")]
    behaviours: usize,
    /// The paper's pruning: drop transitions whose |dx|, |dy|, |dtheta| are all below this.
    #[arg(long, value_name = "THRESHOLD")]
    prune: Option<f64>,
    /// Time limit for the whole plan (every ILP solve together), in seconds.
    #[arg(long, default_value_t = 10.0, value_name = "SECONDS")]
    time_limit: f64,
    /// microlp (pure Rust, driven directly; the default), good-lp-microlp (the same solver
    /// through good_lp; slower) or highs (needs the planner's `highs` feature).
    #[arg(long, default_value = "microlp", value_parser = solver_values())]
    solver: Backend,
}

#[derive(Args)]
struct RouteArgs {
    /// Draw the running daemon's route instead (with --svg): the table, the route planned last
    /// and the path walked.
    #[arg(long, requires = "svg")]
    live: bool,
    #[command(flatten)]
    at: softgait::cli_control::SocketArgs,
    /// Reward table, CSV with the header from,to,dx,dy,dtheta (the learned table's columns too).
    #[arg(long, value_name = "FILE", required_unless_present = "live")]
    rewards: Option<PathBuf>,
    /// The table: TOML with [table] bounds and robot_radius, [[circle]], [[polygon]].
    #[arg(long, value_name = "FILE", required_unless_present = "live")]
    map: Option<PathBuf>,
    /// Where the robot is: X,Y,THETA (theta in degrees).
    #[arg(
        long,
        value_name = "X,Y,THETA",
        allow_hyphen_values = true,
        required_unless_present = "live"
    )]
    start: Option<String>,
    /// The robot's behaviour state (digits, limb 1 leftmost), e.g. 000.
    #[arg(long, value_name = "STATE", required_unless_present = "live")]
    state: Option<String>,
    /// Where to go: X,Y, or X,Y,THETA to arrive with a heading (degrees).
    #[arg(
        long,
        value_name = "X,Y[,THETA]",
        allow_hyphen_values = true,
        required_unless_present = "live"
    )]
    goal: Option<String>,
    /// End the route in this state (e.g. 000, relaxed: a robot that stops relaxes, and the
    /// daemon's routes end so); default: wherever it arrives.
    #[arg(long, value_name = "STATE")]
    end_state: Option<String>,
    /// How close to the goal counts as arrived (the rewards' length unit); default: a quarter
    /// of the longest gait period of the library.
    #[arg(long, value_name = "D")]
    tolerance: Option<f64>,
    /// How close to the goal's heading counts, degrees (with a goal heading).
    #[arg(long, value_name = "DEG", default_value_t = 15.0)]
    heading_tolerance: f64,
    /// Transition times, CSV with the header from,to,seconds (default 1 s each).
    #[arg(long, value_name = "FILE")]
    times: Option<PathBuf>,
    /// Limb K (1 = leftmost digit) is stuck relaxed (0): the library is planned without it.
    #[arg(long, value_name = "K")]
    fail_limb: Option<usize>,
    /// Behaviours per limb (2 for SMA limbs).
    #[arg(long, default_value_t = 2, value_name = "B")]
    behaviours: usize,
    /// Time limit for the route search, seconds.
    #[arg(long, default_value_t = 5.0, value_name = "SECONDS")]
    time_limit: f64,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
    /// Draw the table, the obstacles and the route (each segment's gait) as SVG.
    #[arg(long, value_name = "FILE")]
    svg: Option<PathBuf>,
}

/// A usage error (exit 2, [`Exit::Usage`]): the command line is wrong.
macro_rules! usage {
    ($($t:tt)*) => { anyhow::Error::new(Coded::usage(format!($($t)*))) };
}

fn main() -> ExitCode {
    // SIGPIPE at its default, as for other Unix tools: with stdout closed (`softgait plan ... |
    // head -3`) the process ends quietly, where Rust's SIG_IGN made println! panic on EPIPE.
    // The control socket sends with MSG_NOSIGNAL (cli_control), so a daemon that closes is an
    // error there, not this signal.
    // SAFETY: signal(2) with SIG_DFL, before any other thread exists.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            // A usage error under --json is JSON on stdout too (help and --version are not
            // errors). Which subcommand is unknown yet, so any --json counts.
            if e.use_stderr() && std::env::args_os().any(|a| a == "--json") {
                let text = e.render().to_string();
                let first = text.lines().next().unwrap_or_default();
                json_error(first.trim_start_matches("error: "), Exit::Usage);
            }
            e.exit()
        }
    };
    let json_out = match &cli.command {
        Command::Plan(a) => a.json,
        Command::Route(a) => a.json,
        Command::Control(c) => c.json(),
        Command::Generate { .. } | Command::Record(_) => false,
    };
    let result = match cli.command {
        Command::Plan(args) => plan_command(*args),
        Command::Route(args) => route_command(*args),
        Command::Generate { what, out } => generate(what, out.as_deref()),
        Command::Record(args) => softgait::record::run(&args)
            .map(|()| Exit::Ok)
            .map_err(Into::into),
        Command::Control(c) => softgait::cli_control::run(c)
            .map(|()| Exit::Ok)
            .map_err(Into::into),
    };
    match result {
        Ok(exit) => exit.into(),
        Err(e) => {
            eprintln!("softgait: {e:#}");
            let exit = exit_of(&e);
            if json_out {
                json_error(&format!("{e:#}"), exit);
            }
            exit.into()
        }
    }
}

/// A failure under `--json`, on stdout: `{"ok": false, "error": "...", "exit": N}` (the text
/// is stderr's too).
fn json_error(error: &str, exit: Exit) {
    println!(
        "{}",
        json!({"ok": false, "error": error, "exit": exit.code()})
    );
}

/// `softgait generate`: rendered into memory, then written, so that a failed write is an error
/// (clap_complete panics on one).
fn generate(what: Generated, out: Option<&std::path::Path>) -> Result<Exit> {
    use clap::CommandFactory;
    use clap_complete::Shell;
    use std::io::Write;
    let mut cmd = Cli::command();
    let shell = match what {
        Generated::Man => {
            if let Some(dir) = out {
                clap_mangen::generate_to(cmd, dir).with_context(|| {
                    format!("cannot write the man pages into {}", dir.display())
                })?;
                return Ok(Exit::Ok);
            }
            let mut page = Vec::new();
            clap_mangen::Man::new(cmd).render(&mut page)?;
            std::io::stdout()
                .write_all(&page)
                .context("cannot write the man page")?;
            return Ok(Exit::Ok);
        }
        Generated::CompleteBash => Shell::Bash,
        Generated::CompleteZsh => Shell::Zsh,
        Generated::CompleteFish => Shell::Fish,
    };
    if out.is_some() {
        return Err(usage!("--out is for man pages; completions go to stdout"));
    }
    let mut script = Vec::new();
    clap_complete::generate(shell, &mut cmd, "softgait", &mut script);
    std::io::stdout()
        .write_all(&script)
        .context("cannot write the completions")?;
    Ok(Exit::Ok)
}

/// The exit code an error carries ([`Coded`], or a [`CliError`]'s), else [`Exit::Failed`].
fn exit_of(e: &anyhow::Error) -> Exit {
    e.chain()
        .find_map(|c| {
            c.downcast_ref::<Coded>()
                .map(|c| c.exit)
                .or_else(|| c.downcast_ref::<CliError>().map(CliError::exit))
                .or_else(|| {
                    c.downcast_ref::<softgait::record::RecordCliError>()
                        .map(softgait::record::RecordCliError::exit)
                })
        })
        .unwrap_or(Exit::Failed)
}

/// A planner's refusal with its exit code: no gait (infeasible), a request the options made
/// wrong (usage), or a table the planner cannot use (failed).
fn plan_failure(e: PlanError) -> anyhow::Error {
    let exit = match &e {
        PlanError::Infeasible
        | PlanError::NoSolutionInTime(_)
        | PlanError::StartCannotReachGait(_)
        | PlanError::Cycles(_) => Exit::Infeasible,
        PlanError::BadRequest(_)
        | PlanError::StartNotInGraph(_)
        | PlanError::LMaxTooLarge(_)
        | PlanError::TMaxOutOfRange(_) => Exit::Usage,
        PlanError::MissingReward(_)
        | PlanError::TimeOutOfRange { .. }
        | PlanError::RewardOutOfRange { .. }
        | PlanError::CutRounds(_)
        | PlanError::Solver(_) => Exit::Failed,
    };
    match exit {
        Exit::Failed => e.into(),
        _ => anyhow::Error::new(Coded {
            exit,
            message: e.to_string(),
        }),
    }
}

fn parse_cycle_len(text: &str) -> Result<CycleBounds> {
    let bad = || usage!("--cycle-len: expected MIN..MAX such as 3..4, not `{text}`");
    let (lo, hi) = text.split_once("..").ok_or_else(bad)?;
    let lo: usize = lo.trim().parse().map_err(|_| bad())?;
    let hi: usize = hi.trim().parse().map_err(|_| bad())?;
    if lo < 2 || lo > hi {
        return Err(usage!(
            "--cycle-len: need 2 <= MIN <= MAX, not {lo}..{hi} (a cycle has at least 2 transitions)"
        ));
    }
    Ok(CycleBounds::between(lo, hi))
}

/// A CSV file, at most `softgait::config::MAX_CSV_BYTES` (a device or a huge file is refused
/// after that much, not read until memory runs out).
fn read(path: &std::path::Path, what: &str) -> Result<String> {
    softgait::config::read_text_bounded(path, softgait::config::MAX_CSV_BYTES)
        .with_context(|| format!("cannot read {what} {}", path.display()))
}

/// The start of a table `text` up to its `max_rows`-th data row (blank and `#` lines are not
/// rows, the first row is the header), and the line of the first row past them if there is
/// one. Parsing only that start keeps memory to what the table can hold: the parser builds
/// every row before it checks them, about 50 bytes per byte of text.
fn rows_within(text: &str, max_rows: usize) -> (&str, Option<usize>) {
    let mut rows = 0usize;
    let mut offset = 0;
    for (i, line) in text.split_inclusive('\n').enumerate() {
        let l = line.trim().trim_start_matches('\u{feff}');
        if !l.is_empty() && !l.starts_with('#') {
            rows += 1;
            // The header, then the rows.
            if rows > max_rows.saturating_add(1) {
                return (&text[..offset], Some(i + 1));
            }
        }
        offset += line.len();
    }
    (text, None)
}

/// The most data rows a table for `limbs` digits of `behaviours` can have: one per transition.
fn max_rows(text: &str, behaviours: usize) -> usize {
    let width = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .nth(1)
        .and_then(|l| l.split(',').next())
        .map_or(0, |f| f.trim().chars().count());
    match Model::new(width, behaviours) {
        Ok(m) => m.state_count() * (m.state_count() - 1),
        // Too wide or no rows: the first row alone shows the error.
        Err(_) => 1,
    }
}

/// Checks `text` with `parse` on no more rows than a complete table has.
fn parse_bounded<T, E: std::fmt::Display>(
    path: &std::path::Path,
    text: &str,
    max: usize,
    parse: impl Fn(&str) -> std::result::Result<T, E>,
) -> Result<T> {
    let (head, extra) = rows_within(text, max);
    match (parse(head), extra) {
        (Err(e), _) => bail!("{}: {e}", path.display()),
        (Ok(_), Some(line)) => bail!(
            "{}: line {line}: more rows than the {max} transitions of this robot (a table has one \
             row per transition)",
            path.display()
        ),
        (Ok(t), None) => Ok(t),
    }
}

/// The task of the options, by the planner's vocabulary (the same parser and validation as
/// `softgait task` and the daemon's `[task]`). Unlike the daemon's task, a plan may have both
/// --l-max and --t-max (both bounds apply): each is then checked as a task of its own.
fn task_from_args(a: &PlanArgs) -> Result<(Task, Option<u32>)> {
    let objective = a.objective;
    let bounds = [
        a.eps_x.as_deref(),
        a.eps_y.as_deref(),
        a.eps_theta.as_deref(),
    ];
    let task = |l_max, t_max| {
        softgait::cli_control::task_from_options(objective, bounds, l_max, t_max)
            .map_err(CliError::Task)
    };
    match (a.l_max, a.t_max) {
        (Some(l), Some(t)) => {
            task(Some(l), None)?;
            Ok((task(None, Some(t))?, Some(l)))
        }
        (l, t) => Ok((task(l, t)?, None)),
    }
}

fn plan_command(a: PlanArgs) -> Result<Exit> {
    let (task, also_l_max) = task_from_args(&a)?;
    let text = read(&a.rewards, "the reward table")?;
    let rewards = parse_bounded(&a.rewards, &text, max_rows(&text, a.behaviours), |t| {
        Rewards::from_csv_inferred(t, a.behaviours)
    })?;
    let model = rewards.model();
    let mut graph = Graph::complete(model);
    let mut stuck = None;
    if let Some(k) = a.fail_limb {
        let s = model
            .stuck_limb(k, 0)
            .map_err(|e| usage!("--fail-limb: {e}"))?;
        graph.apply_stuck_limb(s);
        stuck = Some(s);
    }
    if let Some(th) = a.prune {
        if !(th.is_finite() && th >= 0.0) {
            return Err(usage!(
                "--prune: the threshold must be a non-negative number"
            ));
        }
        rewards.prune_below(&mut graph, th);
    }

    let times = match (task.t_max, &a.times) {
        (Some(_), Some(path)) => {
            let text = read(path, "the transition times")?;
            let n = model.state_count();
            Some(parse_bounded(path, &text, n * (n - 1), |t| {
                TransitionTimes::from_csv(t, model)
            })?)
        }
        _ => None,
    };
    let mut req = PlanRequest::for_task(&task, times).map_err(CliError::Task)?;
    if also_l_max.is_some() {
        req.l_max = also_l_max;
    }
    req.formulation = match a.formulation {
        Some(f) => f,
        None if a.cycle_len.is_some() => Formulation::Cycles,
        None => Formulation::default(),
    };
    if let Some(cl) = &a.cycle_len {
        if req.formulation != Formulation::Cycles {
            return Err(usage!(
                "--cycle-len restricts the simple cycles: it needs --formulation cycles"
            ));
        }
        req.cycle_bounds = parse_cycle_len(cl)?;
    }
    if let Some(s) = &a.from {
        let state = model.parse_state(s).map_err(|e| usage!("--from: {e}"))?;
        if !graph.contains_state(state) {
            return Err(usage!(
                "--from: state {s} is impossible with limb {} stuck",
                a.fail_limb.unwrap_or(0)
            ));
        }
        req.start = Some(state);
    }
    if !(a.time_limit.is_finite() && a.time_limit > 0.0) {
        return Err(usage!("--time-limit: must be a positive number of seconds"));
    }
    req.time_limit_s = a.time_limit;
    req.backend = a.solver;

    let t0 = Instant::now();
    let result = planner::plan(&graph, &rewards, &req);
    let solve_ms = t0.elapsed().as_secs_f64() * 1e3;
    let p = match result {
        Ok(p) => p,
        Err(PlanError::Infeasible) => {
            return Err(anyhow::Error::new(Coded::infeasible(format!(
                "infeasible: no gait satisfies the bounds within the budget (task {}, {})",
                task.objective,
                describe_budget(&req)
            ))));
        }
        Err(e) => return Err(plan_failure(e)),
    };

    let title = format!(
        "task {}: J = ({}, {}, {}), {} transitions{}",
        task.objective,
        num(p.objective.dx),
        num(p.objective.dy),
        num(p.objective.dtheta),
        p.length,
        if p.optimal { ", optimal" } else { "" }
    );
    if let Some(path) = &a.svg {
        let svg = render::svg(&graph, Some(&rewards), &p.gait, stuck, &title);
        std::fs::write(path, svg).with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let Some(path) = &a.dot {
        let dot = render::dot(&graph, Some(&rewards), Some(&p.gait));
        std::fs::write(path, dot).with_context(|| format!("cannot write {}", path.display()))?;
    }
    if a.json {
        println!("{}", to_json(&model, &graph, &rewards, &req, &p, solve_ms));
    } else {
        print_human(&a, &model, &graph, &rewards, &req, &p, solve_ms);
    }
    Ok(Exit::Ok)
}

fn describe_budget(req: &PlanRequest) -> String {
    let mut parts = Vec::new();
    if let Some(l) = req.l_max {
        parts.push(format!("l_max {l}"));
    }
    if let Some(t) = &req.time_budget {
        parts.push(format!("t_max {} s", t.t_max));
    }
    parts.join(", ")
}

/// A number without float noise: 34.5, not 34.50000000001.
fn num(v: f64) -> String {
    let r = (v * 1e6).round() / 1e6;
    if r == 0.0 { "0".into() } else { format!("{r}") }
}

fn names(model: &Model, states: &[planner::State]) -> Vec<String> {
    states.iter().map(|&s| model.format_state(s)).collect()
}

fn formulation_name(f: Formulation) -> &'static str {
    f.name()
}

/// `--formulation`'s values, the planner's names: listed in help, a bad one exits 2 naming them.
fn formulation_values() -> impl clap::builder::TypedValueParser<Value = Formulation> {
    use clap::builder::TypedValueParser;
    let all = [Formulation::Search, Formulation::Flow, Formulation::Cycles];
    clap::builder::PossibleValuesParser::new(all.map(Formulation::name))
        .try_map(|s| s.parse::<Formulation>())
}

/// `--solver`'s values.
fn solver_values() -> impl clap::builder::TypedValueParser<Value = Backend> {
    use clap::builder::TypedValueParser;
    clap::builder::PossibleValuesParser::new(["microlp", "good-lp-microlp", "highs"]).map(|s| {
        match s.as_str() {
            "good-lp-microlp" => Backend::GoodLpMicroLp,
            "highs" => Backend::Highs,
            _ => Backend::MicroLp,
        }
    })
}

fn to_json(
    model: &Model,
    graph: &Graph,
    rewards: &Rewards,
    req: &PlanRequest,
    p: &Plan,
    solve_ms: f64,
) -> serde_json::Value {
    let cycles: Vec<_> = p
        .cycles
        .iter()
        .map(|c| {
            let mut states = names(model, &c.states);
            if let Some(first) = states.first().cloned() {
                states.push(first);
            }
            json!({"states": states, "count": c.count})
        })
        .collect();
    let arcs: Vec<_> = p
        .circulation
        .iter()
        .map(|(t, k)| {
            let r = rewards.mean(t).unwrap_or_default();
            json!({
                "from": model.format_state(t.from),
                "to": model.format_state(t.to),
                "count": k,
                "reward": {"x": r.dx, "y": r.dy, "theta": r.dtheta},
            })
        })
        .collect();
    json!({
        "task": req.objective.name(),
        "objective": {"x": p.objective.dx, "y": p.objective.dy, "theta": p.objective.dtheta},
        "length": p.length,
        "time_s": p.time,
        "walk": names(model, p.gait.walk()),
        "empty": p.gait.is_empty(),
        "transit": names(model, &p.transit),
        "cycles": cycles,
        "arcs": arcs,
        "optimal": p.optimal,
        "gap": p.gap,
        "bound": p.bound,
        "solve_ms": solve_ms,
        "formulation": formulation_name(req.formulation),
        "solves": p.stats.solves,
        "cuts": p.stats.cuts,
        "simple_cycles": p.stats.simple_cycles,
        "limbs": model.limbs(),
        "states": graph.state_count(),
        "transitions": graph.transition_count(),
    })
}

fn print_human(
    a: &PlanArgs,
    model: &Model,
    graph: &Graph,
    rewards: &Rewards,
    req: &PlanRequest,
    p: &Plan,
    solve_ms: f64,
) {
    let mut robot = format!(
        "{} limbs, {} of {} states, {} transitions",
        model.limbs(),
        graph.state_count(),
        model.state_count(),
        graph.transition_count()
    );
    if let Some(k) = a.fail_limb {
        robot.push_str(&format!(", limb {k} stuck relaxed"));
    }
    println!(
        "task       {} ({}; {})",
        req.objective.name(),
        robot,
        describe_budget(req)
    );
    let bounds: Vec<String> = planner::Component::ALL
        .into_iter()
        .filter_map(|c| {
            let b = req.bounds.get(c);
            (b.lo.is_finite() || b.hi.is_finite())
                .then(|| format!("{} in [{}, {}]", c.name(), num(b.lo), num(b.hi)))
        })
        .collect();
    if !bounds.is_empty() {
        println!("bounds     {}", bounds.join(", "));
    }
    if p.gait.is_empty() {
        println!(
            "empty gait: nothing moves. Standing still is the best gait for {} within the bounds.",
            req.objective.name()
        );
    }
    println!(
        "objective  x = {}  y = {}  theta = {}",
        num(p.objective.dx),
        num(p.objective.dy),
        num(p.objective.dtheta)
    );
    let mut len = format!("{} transitions", p.length);
    if let Some(t) = p.time {
        len.push_str(&format!(", {} s", num(t)));
    }
    println!("length     {len}");
    if !p.transit.is_empty() {
        println!("transit    {}", names(model, &p.transit).join(" -> "));
    }
    println!("walk       {}", render::strip_text(model, &p.gait));
    for (i, c) in p.cycles.iter().enumerate() {
        let mut states = names(model, &c.states);
        if let Some(first) = states.first().cloned() {
            states.push(first);
        }
        let sum = c
            .states
            .iter()
            .zip(c.states.iter().cycle().skip(1))
            .filter_map(|(&f, &t)| rewards.mean(planner::Transition::new(f, t)))
            .fold(planner::Reward::ZERO, |acc, r| acc + r);
        println!(
            "{} {} x {}   J_i = ({}, {}, {})",
            if i == 0 { "cycles    " } else { "          " },
            c.count,
            states.join(" -> "),
            num(sum.dx),
            num(sum.dy),
            num(sum.dtheta)
        );
    }
    let proof = if p.optimal {
        "proven optimal".to_string()
    } else {
        match p.gap {
            Some(g) => format!("NOT proven optimal (time limit; gap {:.2}%)", g * 100.0),
            None => "NOT proven optimal (time limit)".to_string(),
        }
    };
    let mut how = format!(
        "{} formulation, {} solve{}",
        formulation_name(req.formulation),
        p.stats.solves,
        if p.stats.solves == 1 { "" } else { "s" }
    );
    if p.stats.cuts > 0 {
        how.push_str(&format!(", {} connectivity cuts", p.stats.cuts));
    }
    if let Some(k) = p.stats.simple_cycles {
        how.push_str(&format!(", {k} simple cycles"));
    }
    println!("solve      {solve_ms:.2} ms, {proof} ({how})");
}

/// `X,Y` or `X,Y,THETA`, each finite.
fn parse_numbers(flag: &str, text: &str, lens: &[usize]) -> Result<Vec<f64>> {
    let v: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| usage!("{flag} {text:?}: {e}"))?;
    if !lens.contains(&v.len()) || !v.iter().all(|x| x.is_finite()) {
        return Err(usage!(
            "{flag} {text:?}: expected {} finite numbers separated by commas",
            lens.iter()
                .map(|n| n.to_string())
                .collect::<Vec<_>>()
                .join(" or ")
        ));
    }
    Ok(v)
}

fn route_command(a: RouteArgs) -> Result<Exit> {
    use planner::motion::Pose2;
    use planner::route::{
        Goal, Lattice, LibrarySpec, RouteError, RouteRequest, gait_library, plan_route,
    };
    if a.live {
        let svg = a
            .svg
            .as_deref()
            .ok_or_else(|| usage!("--live needs --svg FILE"))?;
        softgait::cli_control::live_route_svg(&a.at, svg)?;
        return Ok(Exit::Ok);
    }
    // clap requires these unless --live.
    let need = |v: Option<String>, name: &str| v.ok_or_else(|| usage!("{name} is required"));
    let rewards_path = a
        .rewards
        .clone()
        .ok_or_else(|| usage!("--rewards is required"))?;
    let map_path = a.map.clone().ok_or_else(|| usage!("--map is required"))?;
    let (start_text, state_text, goal_text) = (
        need(a.start.clone(), "--start")?,
        need(a.state.clone(), "--state")?,
        need(a.goal.clone(), "--goal")?,
    );
    let text = read(&rewards_path, "the reward table")?;
    let rewards = parse_bounded(&rewards_path, &text, max_rows(&text, a.behaviours), |t| {
        Rewards::from_csv_inferred(t, a.behaviours)
    })?;
    let model = rewards.model();
    let map = softgait::map::read_map(&map_path)?;
    let mut graph = Graph::complete(model);
    if let Some(k) = a.fail_limb {
        let s = model
            .stuck_limb(k, 0)
            .map_err(|e| usage!("--fail-limb: {e}"))?;
        graph.apply_stuck_limb(s);
    }
    let state = model
        .parse_state(&state_text)
        .map_err(|e| usage!("--state: {e}"))?;
    if !graph.contains_state(state) {
        return Err(usage!(
            "--state {}: impossible with limb {} stuck",
            state_text,
            a.fail_limb.unwrap_or(0)
        ));
    }
    let end_state = match &a.end_state {
        Some(t) => {
            let s = model
                .parse_state(t)
                .map_err(|e| usage!("--end-state: {e}"))?;
            if !graph.contains_state(s) {
                return Err(usage!("--end-state {t}: impossible with the stuck limb"));
            }
            Some(s)
        }
        None => None,
    };
    let times = match &a.times {
        Some(path) => {
            let text = read(path, "the transition times")?;
            let n = model.state_count();
            parse_bounded(path, &text, n * (n - 1), |t| {
                TransitionTimes::from_csv(t, model)
            })?
        }
        None => TransitionTimes::uniform(model, 1.0),
    };
    let start = parse_numbers("--start", &start_text, &[3])?;
    let goal_v = parse_numbers("--goal", &goal_text, &[2, 3])?;
    if !(a.time_limit.is_finite() && a.time_limit > 0.0) {
        return Err(usage!("--time-limit: must be a positive number of seconds"));
    }
    if !(a.heading_tolerance.is_finite() && a.heading_tolerance >= 0.0) {
        return Err(usage!(
            "--heading-tolerance: must be a number of degrees >= 0"
        ));
    }
    let t0 = Instant::now();
    let (library, missing) = gait_library(&graph, &rewards, &times, &LibrarySpec::default());
    let Some(lattice) = Lattice::of(&library) else {
        let why: Vec<String> = missing.iter().map(|(n, e)| format!("{n}: {e}")).collect();
        return Err(anyhow::Error::new(Coded::infeasible(format!(
            "no gait moves the robot on these rewards ({})",
            why.join("; ")
        ))));
    };
    let tolerance = a.tolerance.unwrap_or(lattice.default_tolerance());
    if !(tolerance.is_finite() && tolerance > 0.0) {
        return Err(usage!("--tolerance: must be a positive number"));
    }
    let goal = Goal {
        x: goal_v[0],
        y: goal_v[1],
        tolerance,
        heading: goal_v
            .get(2)
            .map(|h| (h.to_radians(), a.heading_tolerance.to_radians())),
    };
    let gaits: Vec<_> = library.iter().map(|p| p.gait.clone()).collect();
    let req = RouteRequest {
        map: &map,
        graph: &graph,
        rewards: &rewards,
        times: &times,
        library: &gaits,
        start: Pose2::new(start[0], start[1], start[2].to_radians()),
        start_state: state,
        goal,
        cell: lattice.cell,
        cell_deg: lattice.cell_deg,
        max_expansions: 500_000,
        time_limit_s: Some(a.time_limit),
        end_state,
    };
    let routed = plan_route(&req);
    let plan_ms = t0.elapsed().as_secs_f64() * 1e3;
    let route = match routed {
        Ok(r) => r,
        Err(e) => {
            if a.json {
                println!(
                    "{}",
                    json!({"reached": false, "error": e.to_string(), "plan_ms": plan_ms})
                );
            }
            eprintln!("softgait: no route: {e}");
            return Ok(match e {
                RouteError::Map(_) => Exit::Failed,
                RouteError::NotFinite | RouteError::Cell => Exit::Usage,
                // Blocked, off the table, enclosed, no gait, out of budget: no route exists
                // (or none was found) for a well-formed request.
                _ => Exit::Infeasible,
            });
        }
    };
    if let Some(path) = &a.svg {
        let svg = render::route_svg(&map, &route, None, Some(goal));
        std::fs::write(path, svg).with_context(|| format!("cannot write {}", path.display()))?;
    }
    let states = |w: &[planner::State]| names(&model, w);
    if a.json {
        let poses: Vec<[f64; 3]> = route
            .poses
            .iter()
            .map(|p| [p.x, p.y, p.heading_deg()])
            .collect();
        let segments: Vec<_> = route
            .segments
            .iter()
            .map(|s| json!({"gait": s.gait, "walk": states(&s.walk), "periods": s.periods}))
            .collect();
        println!(
            "{}",
            json!({
                "reached": true,
                "walk": states(&route.walk),
                "poses": poses,
                "segments": segments,
                "transitions": route.transitions(),
                "time_s": route.time_s,
                "plan_ms": plan_ms,
                "optimal": route.optimal,
                "tolerance": tolerance,
            })
        );
    } else {
        let end = route.poses[route.poses.len() - 1];
        println!(
            "route      {} transitions, {:.1} s, planned in {plan_ms:.1} ms{}",
            route.transitions(),
            route.time_s,
            if route.optimal {
                ", optimal on its lattice"
            } else {
                " (the search's budget ran out first)"
            }
        );
        println!(
            "ends at    ({:.2}, {:.2}, {:.1} deg), tolerance {tolerance}",
            end.x,
            end.y,
            end.heading_deg()
        );
        for s in &route.segments {
            println!(
                "  {:16} x{:<3} {}",
                s.gait,
                s.periods,
                states(&s.walk).join(" ")
            );
        }
        for (name, why) in &missing {
            println!("no gait for {name}: {why}");
        }
    }
    Ok(Exit::Ok)
}

#[cfg(test)]
mod tests {
    use super::Cli;
    use clap::CommandFactory;

    /// Every option and argument of every subcommand, by its path, that `--help` shows with no
    /// text.
    fn undocumented(cmd: &clap::Command, path: &str) -> Vec<String> {
        let mut out: Vec<String> = cmd
            .get_arguments()
            .filter(|a| !a.is_hide_set() && a.get_help().is_none())
            .map(|a| format!("{path} {}", a.get_id()))
            .collect();
        for sub in cmd.get_subcommands() {
            out.extend(undocumented(sub, &format!("{path} {}", sub.get_name())));
        }
        out
    }

    #[test]
    fn every_option_has_help() {
        let cmd = Cli::command();
        cmd.clone().debug_assert();
        assert_eq!(undocumented(&cmd, "softgait"), Vec::<String>::new());
    }
}
