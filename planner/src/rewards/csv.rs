//! The reward-table CSV codec: the one reader and writer of the project's arc tables, on the
//! `csv` crate (RFC 4180: a quoted cell such as `"000"` reads as `000`).
//!
//! A table is a header and one row per arc, in one of three column sets ([`Columns`]):
//! ```text
//! from,to,dx,dy,dtheta                                            Means: the paper's table
//! from,to,dx,dy,dtheta,count,var_dx,var_dy,var_dtheta             Stats: with the samples' statistics
//! from,to,dx,dy,dtheta,count,var_dx,var_dy,var_dtheta,weight,seconds   Learner: the daemon's learned-rewards.csv
//! ```
//! Blank lines and lines starting with `#` are skipped, cells are trimmed, a byte-order mark is
//! ignored, line ends may be `\n` or `\r\n`. Every row obeys the same rules whoever reads it:
//! states of the robot's model, `from` != `to`, each arc at most once, every number finite,
//! |dx|, |dy|, |dtheta| within the per-transition limit, `count` a whole number, variances,
//! `weight` and `seconds` not negative. A table is at most [`MAX_CSV_BYTES`]. [`write`] encodes
//! rows and reads its own text back with these rules, so it never hands out a table that
//! [`ArcReader`] refuses. Errors name the line and field ([`CsvError`]).

use super::{ArcStats, MAX_DISPLACEMENT, MAX_ROTATION_DEG, Reward, Rewards, TransitionTimes};
use crate::graph::Transition;
use crate::model::{Model, ModelError, State};
use std::fmt;
use thiserror::Error;

/// The largest table read or written: a complete table with the learner's columns for 8 limbs
/// (65,280 arcs, each row at most about 240 bytes) fits.
pub const MAX_CSV_BYTES: u64 = 16 << 20;

const NAMES: [&str; 11] = [
    "from",
    "to",
    "dx",
    "dy",
    "dtheta",
    "count",
    "var_dx",
    "var_dy",
    "var_dtheta",
    "weight",
    "seconds",
];

/// The column set of an arc table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Columns {
    /// `from,to,dx,dy,dtheta`: the mean rewards (the paper's table).
    Means,
    /// Means plus `count,var_dx,var_dy,var_dtheta`.
    Stats,
    /// Stats plus the learner's `weight,seconds` (the daemon's `learned-rewards.csv`).
    Learner,
}

impl Columns {
    pub const ALL: [Columns; 3] = [Columns::Means, Columns::Stats, Columns::Learner];

    /// The header's names in order.
    pub fn names(self) -> &'static [&'static str] {
        match self {
            Columns::Means => &NAMES[..5],
            Columns::Stats => &NAMES[..9],
            Columns::Learner => &NAMES[..],
        }
    }

    /// The header line, e.g. `from,to,dx,dy,dtheta`.
    pub fn header(self) -> String {
        self.names().join(",")
    }
}

/// One arc of a table. Columns a table does not have read as their defaults: one sample
/// (`count` 1, `weight` 1), variance 0, `seconds` 0 (unknown).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArcRow {
    pub transition: Transition,
    /// The mean reward [dx, dy, dtheta].
    pub mean: Reward,
    /// The number of samples behind the mean.
    pub count: u64,
    /// The samples' variance per component (0 while fewer than two).
    pub variance: Reward,
    /// The learner's effective number of samples (its forgetting weighs old samples less); 0
    /// for a prior not yet confirmed by a sample of this robot.
    pub weight: f64,
    /// The transition's mean duration in seconds; 0 when not known.
    pub seconds: f64,
}

impl ArcRow {
    /// A row with only a mean (one sample).
    pub fn mean(transition: Transition, mean: Reward) -> ArcRow {
        ArcRow {
            transition,
            mean,
            count: 1,
            variance: Reward::ZERO,
            weight: 1.0,
            seconds: 0.0,
        }
    }
}

/// The most |dx|, |dy| and |dtheta| the planner accepts for one transition.
pub const PLANNER_LIMIT: Reward = Reward {
    dx: MAX_DISPLACEMENT,
    dy: MAX_DISPLACEMENT,
    dtheta: MAX_ROTATION_DEG,
};

/// An error reading or writing a table: where it is (line, field) and what is wrong.
///
/// Displayed as `line 3, field `dx`: `abc` is not a number`; [`CsvError::in_file`] gives the
/// `path:3: field `dx`: ...` form.
#[derive(Debug)]
pub struct CsvError {
    /// The line of the table (1-based), if the error is on one.
    pub line: Option<usize>,
    /// The column's name, if the error is in one field.
    pub field: Option<&'static str>,
    /// Boxed: the error stays small on the success path of every `Result`.
    pub problem: Box<CsvProblem>,
}

/// What is wrong in a table.
#[derive(Debug, Error)]
pub enum CsvProblem {
    #[error("the table is empty: expected the header {expected}")]
    Empty { expected: String },
    #[error("the header must be {expected}, found `{found}`")]
    Header { expected: String, found: String },
    #[error("expected {expected} fields, found {found}")]
    FieldCount { expected: usize, found: usize },
    #[error("not CSV: {source}")]
    Syntax {
        #[source]
        source: ::csv::Error,
    },
    #[error("`{text}` is not a number")]
    NotANumber {
        text: String,
        #[source]
        source: std::num::ParseFloatError,
    },
    #[error("`{text}` is not a finite number")]
    NotFinite { text: String },
    #[error("`{text}` is not a whole number of samples")]
    NotACount {
        text: String,
        #[source]
        source: std::num::ParseIntError,
    },
    #[error("`{text}` is negative")]
    Negative { text: String },
    #[error("`{text}` is not positive")]
    NotPositive { text: String },
    #[error("{}", state_problem(source))]
    State {
        #[source]
        source: ModelError,
    },
    /// The robot inferred from the table's first state is not one the planner supports.
    #[error("{source}")]
    Model {
        #[source]
        source: ModelError,
    },
    #[error("an arc must change state (from = to)")]
    SelfLoop,
    #[error("duplicate arc {from}->{to} (first given on line {first})")]
    Duplicate {
        from: String,
        to: String,
        first: usize,
    },
    #[error(
        "arc {from}->{to}: {field} = {value} is beyond what one transition can do (|{field}| <= {limit})"
    )]
    OutOfRange {
        from: String,
        to: String,
        field: &'static str,
        value: String,
        limit: f64,
    },
    #[error("missing arc {from}->{to}: no line gives it ({missing} arcs missing in all)")]
    Missing {
        from: String,
        to: String,
        missing: usize,
    },
    #[error("the table is {size} bytes, more than the {limit} a table may have")]
    TooLarge { size: usize, limit: u64 },
    #[error("cannot encode the table: {source}")]
    Write {
        #[source]
        source: ::csv::Error,
    },
}

fn state_problem(e: &ModelError) -> String {
    match e {
        ModelError::WrongWidth { text, found, limbs } => {
            format!("state `{text}` has {found} digits, expected {limbs} (one per limb)")
        }
        other => other.to_string(),
    }
}

impl CsvError {
    fn table(problem: CsvProblem) -> CsvError {
        CsvError {
            line: None,
            field: None,
            problem: Box::new(problem),
        }
    }

    fn at_line(line: usize, problem: CsvProblem) -> CsvError {
        CsvError {
            line: Some(line),
            field: None,
            problem: Box::new(problem),
        }
    }

    /// The error as `path:line: field `f`: what`, the compiler's form for a file.
    pub fn in_file<'a>(&'a self, path: &'a str) -> impl fmt::Display + 'a {
        InFile { error: self, path }
    }
}

impl fmt::Display for CsvError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // An out-of-range value's message names its field itself.
        let field = self
            .field
            .filter(|_| !matches!(*self.problem, CsvProblem::OutOfRange { .. }));
        match (self.line, field) {
            (Some(l), Some(name)) => write!(f, "line {l}, field `{name}`: {}", self.problem),
            (Some(l), None) => write!(f, "line {l}: {}", self.problem),
            (None, _) => write!(f, "{}", self.problem),
        }
    }
}

impl std::error::Error for CsvError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        Some(&*self.problem)
    }
}

struct InFile<'a> {
    error: &'a CsvError,
    path: &'a str,
}

impl fmt::Display for InFile<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (p, e) = (self.path, self.error);
        match (e.line, e.field) {
            (Some(l), Some(name)) => write!(f, "{p}:{l}: field `{name}`: {}", e.problem),
            (Some(l), None) => write!(f, "{p}:{l}: {}", e.problem),
            (None, _) => write!(f, "{p}: {}", e.problem),
        }
    }
}

/// The records of a table after its header: blank and comment lines skipped, each record's
/// width checked.
pub(crate) struct Records<'t> {
    inner: ::csv::StringRecordsIntoIter<&'t [u8]>,
    width: usize,
    text: &'t str,
    // The csv crate's line numbers skip blank and comment lines: lines are counted here, from
    // a cursor that only moves forward (byte offset, its line).
    cursor: (usize, usize),
}

/// "`a`, `b` or `c`"
fn either(headers: &[&[&str]]) -> String {
    let names: Vec<String> = headers
        .iter()
        .map(|h| format!("`{}`", h.join(",")))
        .collect();
    match names.split_last() {
        Some((last, rest)) if !rest.is_empty() => format!("{} or {last}", rest.join(", ")),
        _ => names.concat(),
    }
}

impl<'t> Records<'t> {
    /// Opens `text` whose header must be one of `headers`; returns the records and which header.
    pub(crate) fn open(
        text: &'t str,
        headers: &[&[&str]],
    ) -> Result<(Records<'t>, usize), CsvError> {
        if text.len() as u64 > MAX_CSV_BYTES {
            return Err(CsvError::table(CsvProblem::TooLarge {
                size: text.len(),
                limit: MAX_CSV_BYTES,
            }));
        }
        // A byte-order mark (spreadsheets write one) is not part of the header.
        let text = text.strip_prefix('\u{feff}').unwrap_or(text);
        let inner = ::csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .trim(::csv::Trim::All)
            .comment(Some(b'#'))
            .from_reader(text.as_bytes())
            .into_records();
        let mut records = Records {
            inner,
            width: 0,
            text,
            cursor: (0, 1),
        };
        let Some(first) = records.next_record() else {
            return Err(CsvError::table(CsvProblem::Empty {
                expected: either(headers),
            }));
        };
        let (line, header) = first?;
        let found: Vec<&str> = header.iter().collect();
        let Some(which) = headers.iter().position(|h| *h == found.as_slice()) else {
            return Err(CsvError::at_line(
                line,
                CsvProblem::Header {
                    expected: either(headers),
                    found: found.join(","),
                },
            ));
        };
        records.width = headers[which].len();
        Ok((records, which))
    }

    /// The next record that is not blank or a comment, with its line.
    fn next_record(&mut self) -> Option<Result<(usize, ::csv::StringRecord), CsvError>> {
        loop {
            let record = match self.inner.next()? {
                Ok(r) => r,
                Err(source) => {
                    let line = self.line_at(source.position().map_or(0, |p| p.byte()));
                    return Some(Err(CsvError::at_line(line, CsvProblem::Syntax { source })));
                }
            };
            let line = self.line_at(record.position().map_or(0, |p| p.byte()));
            // A line of spaces is one empty cell; an indented `#` line is a comment too.
            let blank = record.len() == 1 && record.get(0) == Some("");
            let comment = record.get(0).is_some_and(|f| f.starts_with('#'));
            if !blank && !comment {
                return Some(Ok((line, record)));
            }
        }
    }
}

impl Records<'_> {
    /// The line of the record the csv crate places at `byte`: its position is where the
    /// previous record ended, before the line ends and `#` lines it skipped.
    fn line_at(&mut self, byte: u64) -> usize {
        let bytes = self.text.as_bytes();
        let mut b = usize::try_from(byte).unwrap_or(usize::MAX).min(bytes.len());
        loop {
            while b < bytes.len() && (bytes[b] == b'\n' || bytes[b] == b'\r') {
                b += 1;
            }
            let line_start = b == 0 || bytes[b - 1] == b'\n';
            if !(line_start && bytes.get(b) == Some(&b'#')) {
                break;
            }
            b = bytes[b..]
                .iter()
                .position(|&c| c == b'\n')
                .map_or(bytes.len(), |i| b + i + 1);
        }
        let (at, line) = self.cursor;
        if b < at {
            return line;
        }
        let line = line + bytes[at..b].iter().filter(|&&c| c == b'\n').count();
        self.cursor = (b, line);
        line
    }
}

impl Iterator for Records<'_> {
    type Item = Result<Row, CsvError>;

    fn next(&mut self) -> Option<Self::Item> {
        Some(self.next_record()?.and_then(|(line, record)| {
            if record.len() != self.width {
                return Err(CsvError::at_line(
                    line,
                    CsvProblem::FieldCount {
                        expected: self.width,
                        found: record.len(),
                    },
                ));
            }
            Ok(Row { line, record })
        }))
    }
}

/// One data record with its line, and typed access to its fields (named from [`NAMES`]).
pub(crate) struct Row {
    pub(crate) line: usize,
    record: ::csv::StringRecord,
}

impl Row {
    pub(crate) fn error(&self, field: &'static str, problem: CsvProblem) -> CsvError {
        CsvError {
            line: Some(self.line),
            field: Some(field),
            problem: Box::new(problem),
        }
    }

    pub(crate) fn text(&self, i: usize) -> &str {
        self.record.get(i).unwrap_or("")
    }

    pub(crate) fn state(
        &self,
        i: usize,
        field: &'static str,
        model: &Model,
    ) -> Result<State, CsvError> {
        model
            .parse_state(self.text(i))
            .map_err(|source| self.error(field, CsvProblem::State { source }))
    }

    /// `from` and `to` as a transition of `model`.
    pub(crate) fn transition(&self, model: &Model) -> Result<Transition, CsvError> {
        let from = self.state(0, "from", model)?;
        let to = self.state(1, "to", model)?;
        if from == to {
            return Err(self.error("to", CsvProblem::SelfLoop));
        }
        Ok(Transition::new(from, to))
    }

    /// A finite number.
    pub(crate) fn number(&self, i: usize, field: &'static str) -> Result<f64, CsvError> {
        let text = self.text(i);
        let v: f64 = text.parse().map_err(|source| {
            self.error(
                field,
                CsvProblem::NotANumber {
                    text: text.to_string(),
                    source,
                },
            )
        })?;
        if !v.is_finite() {
            return Err(self.error(
                field,
                CsvProblem::NotFinite {
                    text: text.to_string(),
                },
            ));
        }
        Ok(v)
    }

    fn count(&self, i: usize) -> Result<u64, CsvError> {
        let text = self.text(i);
        text.parse().map_err(|source| {
            self.error(
                NAMES[i],
                CsvProblem::NotACount {
                    text: text.to_string(),
                    source,
                },
            )
        })
    }
}

/// Where each arc of a model was first given, to refuse a second row for it and to name the
/// first arc no row gives.
pub(crate) struct Seen {
    model: Model,
    // Line of the arc's row, 0 = not yet; indexed from * n + to.
    first_line: Vec<u32>,
}

impl Seen {
    pub(crate) fn new(model: Model) -> Seen {
        let n = model.state_count();
        Seen {
            model,
            first_line: vec![0; n * n],
        }
    }

    /// Records `row`'s arc; an error if an earlier row gave it.
    pub(crate) fn add(&mut self, row: &Row, t: Transition) -> Result<(), CsvError> {
        let slot = t.from.index() * self.model.state_count() + t.to.index();
        match self.first_line[slot] {
            0 => {
                // A 16 MiB table has far fewer than 2^32 lines.
                self.first_line[slot] = u32::try_from(row.line).unwrap_or(u32::MAX).max(1);
                Ok(())
            }
            first => Err(CsvError::at_line(
                row.line,
                CsvProblem::Duplicate {
                    from: self.model.format_state(t.from),
                    to: self.model.format_state(t.to),
                    first: first as usize,
                },
            )),
        }
    }

    /// An error naming the first arc of the model that no row gave.
    pub(crate) fn complete(&self) -> Result<(), CsvError> {
        let n = self.model.state_count();
        let mut missing = (0..n * n).filter(|&i| i / n != i % n && self.first_line[i] == 0);
        let Some(first) = missing.next() else {
            return Ok(());
        };
        Err(CsvError::table(CsvProblem::Missing {
            from: self
                .model
                .format_state(State::from_index_unchecked(first / n)),
            to: self
                .model
                .format_state(State::from_index_unchecked(first % n)),
            missing: 1 + missing.count(),
        }))
    }
}

/// Reads an arc table row by row (memory: the model's n x n first lines, not the table's rows).
pub struct ArcReader<'t> {
    model: Model,
    columns: Columns,
    limit: Reward,
    records: Records<'t>,
    seen: Seen,
}

impl<'t> ArcReader<'t> {
    /// Opens `text` for `model`; its header must be one of `accept`. Means are bounded by
    /// [`PLANNER_LIMIT`] unless [`ArcReader::with_limit`] says less.
    pub fn new(text: &'t str, model: Model, accept: &[Columns]) -> Result<ArcReader<'t>, CsvError> {
        let headers: Vec<&[&str]> = accept.iter().map(|c| c.names()).collect();
        let (records, which) = Records::open(text, &headers)?;
        Ok(ArcReader {
            model,
            columns: accept[which],
            limit: PLANNER_LIMIT,
            records,
            seen: Seen::new(model),
        })
    }

    /// Bounds |dx|, |dy|, |dtheta| of each mean to `limit` (never beyond [`PLANNER_LIMIT`]).
    pub fn with_limit(mut self, limit: Reward) -> ArcReader<'t> {
        self.limit = clamp_limit(limit);
        self
    }

    /// The table's column set.
    pub fn columns(&self) -> Columns {
        self.columns
    }

    /// After the last row: an error naming the first arc of the model that no row gave.
    pub fn check_complete(&self) -> Result<(), CsvError> {
        self.seen.complete()
    }

    fn parse(&mut self, row: &Row) -> Result<ArcRow, CsvError> {
        let model = self.model;
        let transition = row.transition(&model)?;
        self.seen.add(row, transition)?;
        // Every cell a number first (left to right), then the ranges: a row with a mean far
        // off and an infinite variance is reported for its infinite variance.
        let mean = Reward::new(
            row.number(2, "dx")?,
            row.number(3, "dy")?,
            row.number(4, "dtheta")?,
        );
        let mut out = ArcRow::mean(transition, mean);
        // Columns 6.. : variances, weight, seconds; none may be negative.
        let mut rest = [0.0f64; 5];
        let width = self.columns.names().len();
        if self.columns != Columns::Means {
            out.count = row.count(5)?;
            out.weight = out.count as f64;
        }
        for i in 6..width {
            rest[i - 6] = row.number(i, NAMES[i])?;
        }
        let limit = self.limit;
        if let Some(c) = beyond(&mean, &limit) {
            let field = NAMES[2 + c];
            return Err(row.error(
                field,
                CsvProblem::OutOfRange {
                    from: model.format_state(transition.from),
                    to: model.format_state(transition.to),
                    field,
                    value: row.text(2 + c).to_string(),
                    limit: [limit.dx, limit.dy, limit.dtheta][c],
                },
            ));
        }
        if let Some(i) = (6..width).find(|&i| rest[i - 6] < 0.0) {
            return Err(row.error(
                NAMES[i],
                CsvProblem::Negative {
                    text: row.text(i).to_string(),
                },
            ));
        }
        if self.columns != Columns::Means {
            out.variance = Reward::new(rest[0], rest[1], rest[2]);
        }
        if self.columns == Columns::Learner {
            out.weight = rest[3];
            out.seconds = rest[4];
        }
        Ok(out)
    }
}

impl Iterator for ArcReader<'_> {
    type Item = Result<ArcRow, CsvError>;

    fn next(&mut self) -> Option<Self::Item> {
        let row = match self.records.next()? {
            Ok(row) => row,
            Err(e) => return Some(Err(e)),
        };
        Some(self.parse(&row))
    }
}

fn clamp_limit(limit: Reward) -> Reward {
    Reward::new(
        limit.dx.abs().min(PLANNER_LIMIT.dx),
        limit.dy.abs().min(PLANNER_LIMIT.dy),
        limit.dtheta.abs().min(PLANNER_LIMIT.dtheta),
    )
}

/// The first component of `mean` beyond `limit` (0 = dx, 1 = dy, 2 = dtheta).
fn beyond(mean: &Reward, limit: &Reward) -> Option<usize> {
    [
        (mean.dx, limit.dx),
        (mean.dy, limit.dy),
        (mean.dtheta, limit.dtheta),
    ]
    .iter()
    .position(|(v, l)| v.is_nan() || v.abs() > *l)
}

/// A number as the shortest text that reads back to the same f64: plain digits for usual
/// magnitudes, an exponent for tiny or huge ones (Rust's plain form of 1e-300 is 302 digits).
fn number(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 || (1e-5..1e16).contains(&a) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

/// Encodes `rows` of `model` as a table with `columns`, then reads the text back with
/// [`ArcReader`]'s rules (means within `limit`, at most [`MAX_CSV_BYTES`]): a table the reader
/// would refuse is an error naming its line and field, never returned.
pub fn write(
    model: Model,
    columns: Columns,
    limit: Reward,
    rows: impl IntoIterator<Item = ArcRow>,
) -> Result<String, CsvError> {
    let encode_error = |source| CsvError::table(CsvProblem::Write { source });
    let mut w = ::csv::WriterBuilder::new()
        .terminator(::csv::Terminator::Any(b'\n'))
        .from_writer(Vec::new());
    w.write_record(columns.names()).map_err(encode_error)?;
    let width = columns.names().len();
    let mut cells: Vec<String> = Vec::with_capacity(width);
    for r in rows {
        cells.clear();
        cells.push(model.format_state(r.transition.from));
        cells.push(model.format_state(r.transition.to));
        cells.extend([r.mean.dx, r.mean.dy, r.mean.dtheta].map(number));
        if columns != Columns::Means {
            cells.push(r.count.to_string());
            cells.extend([r.variance.dx, r.variance.dy, r.variance.dtheta].map(number));
        }
        if columns == Columns::Learner {
            cells.extend([r.weight, r.seconds].map(number));
        }
        w.write_record(&cells).map_err(encode_error)?;
        // Stop early rather than encode a table far beyond what may be read.
        if w.get_ref().len() as u64 > MAX_CSV_BYTES {
            break;
        }
    }
    let bytes = w
        .into_inner()
        .map_err(|e| encode_error(::csv::Error::from(e.into_error())))?;
    let text = String::from_utf8(bytes).map_err(|e| {
        encode_error(::csv::Error::from(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            e,
        )))
    })?;
    for row in ArcReader::new(&text, model, &[columns])?.with_limit(limit) {
        row?;
    }
    Ok(text)
}

impl Rewards {
    /// Reads a complete table for `model`: every one of its n(n-1) transitions exactly once, in
    /// any of the three column sets ([`Columns`]) (the learner's `weight,seconds` are not kept).
    pub fn from_csv(text: &str, model: Model) -> Result<Rewards, CsvError> {
        let mut reader = ArcReader::new(text, model, &Columns::ALL)?;
        let mut rewards = Rewards::new(model);
        for row in &mut reader {
            let row = row?;
            let slot = rewards.slot(row.transition);
            // The reader gives only transitions of `model`, so the slot exists.
            if let Some(i) = slot {
                rewards.arcs[i] = Some(ArcStats::with_variance(row.mean, row.count, row.variance));
            }
        }
        reader.check_complete()?;
        Ok(rewards)
    }

    /// Reads a complete table whose robot follows from the table: the number of limbs from the
    /// width of the first state, `behaviours` given (2 for SMA limbs).
    pub fn from_csv_inferred(text: &str, behaviours: usize) -> Result<Rewards, CsvError> {
        let headers: Vec<&[&str]> = Columns::ALL.iter().map(|c| c.names()).collect();
        let (mut records, _) = Records::open(text, &headers)?;
        let first = records.next().ok_or_else(|| CsvError {
            line: None,
            field: None,
            problem: Box::new(CsvProblem::Empty {
                expected: format!("`{}`", Columns::Means.header()),
            }),
        })??;
        let width = first.text(0).chars().count();
        let model = Model::new(width, behaviours)
            .map_err(|source| first.error("from", CsvProblem::Model { source }))?;
        Rewards::from_csv(text, model)
    }

    fn rows(&self) -> impl Iterator<Item = ArcRow> + '_ {
        self.iter().map(|(t, s)| ArcRow {
            count: s.count(),
            variance: s.variance().unwrap_or(Reward::ZERO),
            weight: s.count() as f64,
            ..ArcRow::mean(t, s.mean())
        })
    }

    /// The mean rewards, header `from,to,dx,dy,dtheta`, rows in state order. An error (naming
    /// the arc's line and field) for a table [`Rewards::from_csv`] would refuse row by row: a
    /// reward beyond [`MAX_DISPLACEMENT`] or [`MAX_ROTATION_DEG`], or more than
    /// [`MAX_CSV_BYTES`] of text. A table missing arcs is written: it is what is known.
    pub fn to_csv(&self) -> Result<String, CsvError> {
        write(self.model, Columns::Means, PLANNER_LIMIT, self.rows())
    }

    /// As [`Rewards::to_csv`], plus each transition's sample count and variance (0 while fewer
    /// than two samples).
    pub fn to_csv_with_stats(&self) -> Result<String, CsvError> {
        write(self.model, Columns::Stats, PLANNER_LIMIT, self.rows())
    }
}

impl TransitionTimes {
    /// Reads `from,to,seconds`: every transition of `model` once, each time positive.
    pub fn from_csv(text: &str, model: Model) -> Result<TransitionTimes, CsvError> {
        let (records, _) = Records::open(text, &[&["from", "to", "seconds"]])?;
        let n = model.state_count();
        let mut times = TransitionTimes::uniform(model, 0.0);
        let mut seen = Seen::new(model);
        for row in records {
            let row = row?;
            let t = row.transition(&model)?;
            seen.add(&row, t)?;
            let s = row.number(2, "seconds")?;
            if s <= 0.0 {
                return Err(row.error(
                    "seconds",
                    CsvProblem::NotPositive {
                        text: row.text(2).to_string(),
                    },
                ));
            }
            times.seconds[t.from.index() * n + t.to.index()] = s;
        }
        seen.complete()?;
        Ok(times)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const PAPER: &str = include_str!("../../../examples/paper-rewards.csv");

    fn replace_line(line: usize, new: &str) -> String {
        PAPER
            .lines()
            .enumerate()
            .map(|(i, l)| if i + 1 == line { new } else { l })
            .collect::<Vec<_>>()
            .join("\n")
    }

    #[test]
    fn reads_the_papers_table() {
        let r = Rewards::from_csv_inferred(PAPER, 2).unwrap();
        let m = r.model();
        assert_eq!(m.limbs(), 3);
        assert_eq!(r.iter().count(), 56);
        assert_eq!(
            r.mean(t(&m, "001", "111")).unwrap(),
            Reward::new(3.5, 0.5, 0.0)
        );
        assert_eq!(r.get(t(&m, "001", "111")).unwrap().count(), 1);
        // Round trip through both CSV forms.
        assert_eq!(Rewards::from_csv(&r.to_csv().unwrap(), m).unwrap(), r);
        assert_eq!(
            Rewards::from_csv(&r.to_csv_with_stats().unwrap(), m).unwrap(),
            r
        );
        // Windows line ends and a byte-order mark read the same.
        let crlf = format!("\u{feff}{}", PAPER.replace('\n', "\r\n"));
        assert_eq!(Rewards::from_csv(&crlf, m).unwrap(), r);
    }

    #[test]
    fn errors_name_line_and_field() {
        let m = Model::sma(3).unwrap();
        let e = Rewards::from_csv(&replace_line(5, "000,100,abc,0,0"), m).unwrap_err();
        assert_eq!(e.to_string(), "line 5, field `dx`: `abc` is not a number");
        let e = Rewards::from_csv(&replace_line(7, "000,110,0,NaN,5"), m).unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 7, field `dy`: `NaN` is not a finite number"
        );
        let e = Rewards::from_csv(&replace_line(3, "000,0010,0,0,0"), m).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("line 3, field `to`: state `0010` has 4 digits"),
            "{e}"
        );
        let e = Rewards::from_csv(&replace_line(9, "021,000,0,0,0"), m).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("line 9, field `from`: state `021`: limb 2 has `2`"),
            "{e}"
        );
        // Line 3 is 000,010: repeating 000,001 there duplicates line 2 and leaves 000,010 missing.
        let e = Rewards::from_csv(&replace_line(3, "000,001,1,1,1"), m).unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 3: duplicate arc 000->001 (first given on line 2)"
        );
        let e = Rewards::from_csv(&replace_line(3, "# dropped"), m).unwrap_err();
        assert_eq!(
            e.to_string(),
            "missing arc 000->010: no line gives it (1 arcs missing in all)"
        );
        let e = Rewards::from_csv(&replace_line(1, "from,to,x,y,theta"), m).unwrap_err();
        assert!(matches!(*e.problem, CsvProblem::Header { .. }), "{e}");
        assert_eq!(e.line, Some(1));
        let e = Rewards::from_csv(&replace_line(4, "000,011,0,0"), m).unwrap_err();
        assert_eq!(e.to_string(), "line 4: expected 5 fields, found 4");
        let e = Rewards::from_csv("", m).unwrap_err();
        assert!(matches!(*e.problem, CsvProblem::Empty { .. }), "{e}");
    }

    #[test]
    fn a_table_with_quoted_cells_reads_as_the_plain_one() {
        // As a spreadsheet saves it: every cell quoted, so `000` keeps its leading zeros.
        let quoted: String = PAPER
            .lines()
            .map(|l| {
                if l.starts_with('#') || l.trim().is_empty() {
                    format!("{l}\n")
                } else {
                    let cells: Vec<String> = l.split(',').map(|c| format!("\"{c}\"")).collect();
                    format!("{}\n", cells.join(","))
                }
            })
            .collect();
        assert!(quoted.contains("\"000\",\"001\""), "{quoted}");
        let plain = Rewards::from_csv_inferred(PAPER, 2).unwrap();
        assert_eq!(Rewards::from_csv_inferred(&quoted, 2).unwrap(), plain);
        assert_eq!(Rewards::from_csv(&quoted, plain.model()).unwrap(), plain);
    }

    #[test]
    fn line_numbers_count_blank_and_comment_lines() {
        let m = Model::sma(3).unwrap();
        let text = PAPER.replacen("000,010,0,0,0", "\n# a note\n\n000,010,zz,0,0", 1);
        let e = Rewards::from_csv(&text, m).unwrap_err();
        assert_eq!(e.to_string(), "line 6, field `dx`: `zz` is not a number");
        let e = TransitionTimes::from_csv(
            "\n# times\nfrom,to,seconds\n\n00,01,x\n",
            Model::sma(2).unwrap(),
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 5, field `seconds`: `x` is not a number"
        );
    }

    #[test]
    fn transition_times() {
        let m = Model::sma(2).unwrap();
        let mut text = String::from("from,to,seconds\n");
        for a in m.states() {
            for b in m.states() {
                if a != b {
                    text.push_str(&format!(
                        "{},{},{}\n",
                        m.format_state(a),
                        m.format_state(b),
                        1 + a.index()
                    ));
                }
            }
        }
        let times = TransitionTimes::from_csv(&text, m).unwrap();
        assert_eq!(times.get(t(&m, "10", "00")), Some(3.0));
        let bad = text.replace("10,00,3", "10,00,-3");
        let e = TransitionTimes::from_csv(&bad, m).unwrap_err();
        assert!(e.to_string().contains("field `seconds`"), "{e}");
    }

    fn model() -> Model {
        Model::sma(2).unwrap()
    }

    fn t(m: &Model, a: &str, b: &str) -> Transition {
        Transition::new(m.parse_state(a).unwrap(), m.parse_state(b).unwrap())
    }

    fn read_all(text: &str, m: Model, accept: &[Columns]) -> Result<Vec<ArcRow>, CsvError> {
        ArcReader::new(text, m, accept)?.collect()
    }

    #[test]
    fn quoted_cells_read_as_their_text() {
        let m = model();
        let text = "\"from\",\"to\",dx,dy,dtheta\n\"00\",\"01\",\"1.5\", 2 ,\" -3 \"\n";
        let rows = read_all(text, m, &Columns::ALL).unwrap();
        assert_eq!(
            rows,
            [ArcRow::mean(t(&m, "00", "01"), Reward::new(1.5, 2.0, -3.0))]
        );
        // A quoted cell keeps its leading zeros (a spreadsheet quotes `000` so they survive).
        let m3 = Model::sma(3).unwrap();
        let rows = read_all(
            "from,to,dx,dy,dtheta\n\"000\",\"001\",0,0,0\n",
            m3,
            &[Columns::Means],
        )
        .unwrap();
        assert_eq!(rows[0].transition, t(&m3, "000", "001"));
    }

    #[test]
    fn comments_blank_lines_bom_and_crlf_are_skipped() {
        let m = model();
        let text = "\u{feff}# a table\r\n\r\nfrom,to,dx,dy,dtheta\r\n   \r\n  # indented\r\n00,01,1,0,0\r\n";
        let mut r = ArcReader::new(text, m, &Columns::ALL).unwrap();
        assert_eq!(r.columns(), Columns::Means);
        let row = r.next().unwrap().unwrap();
        assert_eq!(row.mean.dx, 1.0);
        assert!(r.next().is_none());
    }

    #[test]
    fn each_error_names_line_and_field() {
        let m = model();
        let h = Columns::Learner.header();
        let cases = [
            (
                "00,01,x,0,0,1,0,0,0,1,1",
                "line 2, field `dx`: `x` is not a number",
            ),
            (
                "00,01,0,inf,0,1,0,0,0,1,1",
                "line 2, field `dy`: `inf` is not a finite number",
            ),
            (
                "00,01,0,0,0,1.5,0,0,0,1,1",
                "line 2, field `count`: `1.5` is not a whole number of samples",
            ),
            (
                "00,01,0,0,0,1,-1,0,0,1,1",
                "line 2, field `var_dx`: `-1` is negative",
            ),
            (
                "00,01,0,0,0,1,0,NaN,0,1,1",
                "line 2, field `var_dy`: `NaN` is not a finite number",
            ),
            (
                "00,01,0,0,0,1,0,0,-0.5,1,1",
                "line 2, field `var_dtheta`: `-0.5` is negative",
            ),
            (
                "00,01,0,0,0,1,0,0,0,-1,1",
                "line 2, field `weight`: `-1` is negative",
            ),
            (
                "00,01,0,0,0,1,0,0,0,1,-2",
                "line 2, field `seconds`: `-2` is negative",
            ),
            (
                "00,001,0,0,0,1,0,0,0,1,1",
                "line 2, field `to`: state `001` has 3 digits, expected 2 (one per limb)",
            ),
            (
                "20,01,0,0,0,1,0,0,0,1,1",
                "line 2, field `from`: state `20`: limb 1 has `2`, not a behaviour 0..1",
            ),
            (
                "01,01,0,0,0,1,0,0,0,1,1",
                "line 2, field `to`: an arc must change state (from = to)",
            ),
            (
                "00,01,0,0,400,1,0,0,0,1,1",
                "line 2: arc 00->01: dtheta = 400 is beyond what one transition can do (|dtheta| <= 360)",
            ),
            (
                "00,01,0,0,0,1,0,0,0,1",
                "line 2: expected 11 fields, found 10",
            ),
            // Every cell a number before any range: the infinite variance is what is named.
            (
                "00,01,5e6,0,0,1,inf,0,0,1,1",
                "line 2, field `var_dx`: `inf` is not a finite number",
            ),
        ];
        for (row, want) in cases {
            let e = read_all(&format!("{h}\n{row}\n"), m, &Columns::ALL).unwrap_err();
            assert_eq!(e.to_string(), want, "{row}");
            assert_eq!(e.line, Some(2), "{row}");
        }
        // The file form, as the daemon reports a learned table.
        let e = read_all(
            &format!("{h}\n00,01,0,0,400,1,0,0,0,1,1\n"),
            m,
            &Columns::ALL,
        )
        .unwrap_err();
        assert_eq!(e.field, Some("dtheta"));
        assert_eq!(
            e.in_file("state/learned-rewards.csv").to_string(),
            "state/learned-rewards.csv:2: field `dtheta`: arc 00->01: dtheta = 400 is beyond what one transition can do (|dtheta| <= 360)"
        );
        // A tighter limit, and a duplicate naming both lines.
        let e = ArcReader::new(
            &format!("{h}\n\n00,01,0,21,0,1,0,0,0,1,1\n"),
            m,
            &Columns::ALL,
        )
        .unwrap()
        .with_limit(Reward::new(20.0, 20.0, 180.0))
        .next()
        .unwrap()
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 3: arc 00->01: dy = 21 is beyond what one transition can do (|dy| <= 20)"
        );
        let e = read_all(
            "from,to,dx,dy,dtheta\n00,01,0,0,0\n# x\n00,01,1,1,1\n",
            m,
            &Columns::ALL,
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "line 4: duplicate arc 00->01 (first given on line 2)"
        );
        let e = read_all(
            "from,to,dx\n",
            m,
            &[Columns::Means, Columns::Stats, Columns::Learner],
        )
        .unwrap_err();
        assert_eq!(e.line, Some(1));
        assert!(
            e.to_string().starts_with(
                "line 1: the header must be `from,to,dx,dy,dtheta`, `from,to,dx,dy,dtheta,count,var_dx,var_dy,var_dtheta` or `"
            ),
            "{e}"
        );
        let e = read_all("# only a comment\n", m, &[Columns::Means]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "the table is empty: expected the header `from,to,dx,dy,dtheta`"
        );
    }

    #[test]
    fn a_table_beyond_the_size_bound_is_refused_read_or_written() {
        let m = model();
        let mut text = Columns::Means.header();
        text.push('\n');
        text.push_str(&"#".repeat(MAX_CSV_BYTES as usize));
        let e = read_all(&text, m, &[Columns::Means]).unwrap_err();
        assert!(matches!(*e.problem, CsvProblem::TooLarge { .. }), "{e}");
        assert!(e.to_string().contains("more than the 16777216"), "{e}");
        // Writing: 10 limbs x 2 behaviours, every arc with statistics, is far beyond 16 MiB.
        let big = Model::sma(10).unwrap();
        let rows = big.states().flat_map(|a| {
            big.states().filter(move |&b| b != a).map(move |b| ArcRow {
                count: u64::MAX,
                variance: Reward::new(1.2345678901234567e-300, 1.0 / 3.0, 2.0 / 3.0),
                ..ArcRow::mean(
                    Transition::new(a, b),
                    Reward::new(-1.0 / 3.0, 1.0 / 7.0, 1.0 / 9.0),
                )
            })
        });
        let e = write(big, Columns::Stats, PLANNER_LIMIT, rows).unwrap_err();
        assert!(matches!(*e.problem, CsvProblem::TooLarge { .. }), "{e}");
    }

    #[test]
    fn the_writer_refuses_what_the_reader_would() {
        let m = model();
        let bad = [
            ArcRow::mean(t(&m, "00", "01"), Reward::new(2e6, 0.0, 0.0)),
            ArcRow::mean(t(&m, "00", "01"), Reward::new(f64::NAN, 0.0, 0.0)),
            ArcRow {
                variance: Reward::new(-1.0, 0.0, 0.0),
                ..ArcRow::mean(t(&m, "00", "01"), Reward::ZERO)
            },
            ArcRow {
                seconds: f64::INFINITY,
                ..ArcRow::mean(t(&m, "00", "01"), Reward::ZERO)
            },
        ];
        for r in bad {
            assert!(
                write(m, Columns::Learner, PLANNER_LIMIT, [r]).is_err(),
                "{r:?}"
            );
        }
        let twice = [ArcRow::mean(t(&m, "00", "01"), Reward::ZERO); 2];
        let e = write(m, Columns::Means, PLANNER_LIMIT, twice).unwrap_err();
        assert!(matches!(*e.problem, CsvProblem::Duplicate { .. }), "{e}");
        // Within a tighter limit only.
        let r = ArcRow::mean(t(&m, "00", "01"), Reward::new(30.0, 0.0, 0.0));
        assert!(write(m, Columns::Means, PLANNER_LIMIT, [r]).is_ok());
        let e = write(m, Columns::Means, Reward::new(20.0, 20.0, 180.0), [r]).unwrap_err();
        assert_eq!(e.field, Some("dx"));
    }

    /// Any finite f64 within [-limit, limit], tiny and huge magnitudes included.
    fn value(limit: f64) -> impl Strategy<Value = f64> {
        prop_oneof![
            (-limit..=limit),
            any::<f64>().prop_filter("within the limit", move |v| v.abs() <= limit),
            Just(0.0),
            Just(-0.0),
            Just(limit),
            Just(-limit),
            Just(f64::MIN_POSITIVE),
            Just(5e-324),
        ]
    }

    fn non_negative() -> impl Strategy<Value = f64> {
        prop_oneof![
            any::<f64>().prop_filter("finite, not negative", |v| v.is_finite() && *v >= 0.0),
            0.0..1e3,
            Just(0.0),
        ]
    }

    fn rows(m: Model) -> impl Strategy<Value = Vec<ArcRow>> {
        let n = m.state_count();
        let arc = (
            value(PLANNER_LIMIT.dx),
            value(PLANNER_LIMIT.dy),
            value(PLANNER_LIMIT.dtheta),
            any::<u64>(),
            (non_negative(), non_negative(), non_negative()),
            non_negative(),
            non_negative(),
        );
        proptest::collection::vec(proptest::option::of(arc), n * n).prop_map(move |arcs| {
            arcs.into_iter()
                .enumerate()
                .filter(|(i, _)| i / n != i % n)
                .filter_map(|(i, a)| {
                    let (dx, dy, dth, count, (vx, vy, vth), weight, seconds) = a?;
                    let from = m.state(i / n).ok()?;
                    let to = m.state(i % n).ok()?;
                    Some(ArcRow {
                        transition: Transition::new(from, to),
                        mean: Reward::new(dx, dy, dth),
                        count,
                        variance: Reward::new(vx, vy, vth),
                        weight,
                        seconds,
                    })
                })
                .collect()
        })
    }

    fn bits(r: &ArcRow) -> [u64; 8] {
        [
            r.mean.dx,
            r.mean.dy,
            r.mean.dtheta,
            r.variance.dx,
            r.variance.dy,
            r.variance.dtheta,
            r.weight,
            r.seconds,
        ]
        .map(f64::to_bits)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        /// Whatever rows within the rules are written, the same rows read back, bit for bit, in
        /// each column set (the columns a set does not have read as their defaults).
        #[test]
        fn every_valid_table_round_trips(
            (m, rows) in (1usize..=3, 2usize..=3)
                .prop_map(|(l, b)| Model::new(l, b).unwrap())
                .prop_flat_map(|m| (Just(m), rows(m))),
        ) {
            for columns in Columns::ALL {
                let text = write(m, columns, PLANNER_LIMIT, rows.iter().copied()).unwrap();
                let back = read_all(&text, m, &[columns]).unwrap();
                prop_assert_eq!(back.len(), rows.len());
                for (a, b) in rows.iter().zip(&back) {
                    let want = match columns {
                        Columns::Means => ArcRow::mean(a.transition, a.mean),
                        Columns::Stats => ArcRow { weight: a.count as f64, seconds: 0.0, ..*a },
                        Columns::Learner => *a,
                    };
                    prop_assert_eq!(bits(&want), bits(b), "{:?} in {:?}:\n{}", a, columns, text);
                    prop_assert_eq!(want.transition, b.transition);
                    prop_assert_eq!(want.count, b.count);
                }
            }
        }
    }
}
