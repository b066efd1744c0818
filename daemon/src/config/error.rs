//! The config's one error type: what is wrong, at which key, on which line.

/// A config error: what is wrong, at which key, on which line.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "{file}:{line}:{column}: {}{message}",
        if key.is_empty() { String::new() } else { format!("{key}: ") }
    )]
    Invalid {
        file: String,
        /// 1-based.
        line: usize,
        /// 1-based, in characters.
        column: usize,
        /// Dotted key, e.g. `loop.rate_hz` or `limb[2].node`; empty for a syntax error at top level.
        key: String,
        message: String,
    },
}
