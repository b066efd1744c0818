//! Reading and parsing a config file: serde's errors located by key and line, then validated.

use super::error::ConfigError;
use super::schema::Config;
use super::span::{duplicate_key_at, key_at, line_col, missing_field};
use super::validate::Validator;
use super::{MAX_CONFIG_BYTES, read_text_bounded};
use std::path::{Path, PathBuf};
use toml::de::DeTable;

impl Config {
    /// Reads and validates a config file (at most [`MAX_CONFIG_BYTES`]).
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        Config::load_with(path, false)
    }

    /// As [`Config::load`], and also checks what the daemon needs from the file system before it
    /// can run: the prior table readable and valid, `state.dir` a directory (or creatable), the
    /// control socket's folder usable and no other file in its place, the iceoryx2 config
    /// readable. `softgaitd --check-config` and the daemon's start both use it, so a config that
    /// passes the check does not then stop the daemon.
    pub fn load_for_daemon(path: &Path) -> Result<Config, ConfigError> {
        Config::load_with(path, true)
    }

    fn load_with(path: &Path, environment: bool) -> Result<Config, ConfigError> {
        let text =
            read_text_bounded(path, MAX_CONFIG_BYTES).map_err(|source| ConfigError::Read {
                path: path.display().to_string(),
                source,
            })?;
        let base = path.parent().unwrap_or(Path::new("."));
        Config::parse_with(&text, &path.display().to_string(), base, environment)
    }

    /// Parses and validates config text. `file` names it in errors; `base` resolves relative paths.
    pub fn parse(text: &str, file: &str, base: &Path) -> Result<Config, ConfigError> {
        Config::parse_with(text, file, base, false)
    }

    fn parse_with(
        text: &str,
        file: &str,
        base: &Path,
        environment: bool,
    ) -> Result<Config, ConfigError> {
        let doc = match DeTable::parse(text) {
            Ok(d) => d,
            Err(e) => {
                let pos = e.span().map_or(0, |s| s.start);
                let (line, column) = line_col(text, pos);
                let message = e.message().trim().to_string();
                // toml names neither the key nor its table: say which.
                let key = if message.starts_with("duplicate key") {
                    duplicate_key_at(text, e.span().unwrap_or(0..0))
                } else {
                    String::new()
                };
                return Err(ConfigError::Invalid {
                    file: file.into(),
                    line,
                    column,
                    key,
                    message,
                });
            }
        };
        let mut cfg: Config = toml::from_str(text).map_err(|e| {
            let pos = e.span().map_or(0, |s| s.start);
            let mut key = key_at(doc.get_ref(), pos);
            // serde names the missing field only in its message; the span is the enclosing table.
            if let Some(field) = missing_field(e.message()) {
                if key.is_empty() {
                    key = field.to_string();
                } else {
                    key = format!("{key}.{field}");
                }
            }
            let (line, column) = line_col(text, pos);
            ConfigError::Invalid {
                file: file.into(),
                line,
                column,
                key: if key.is_empty() {
                    "(top level)".into()
                } else {
                    key
                },
                message: e.message().trim().to_string(),
            }
        })?;
        let v = Validator {
            text,
            file,
            doc: doc.get_ref(),
        };
        v.check(&cfg)?;
        cfg.resolve_paths(base);
        v.check_resolved(&cfg)?;
        if environment {
            v.check_environment(&cfg)?;
        }
        Ok(cfg)
    }

    fn resolve_paths(&mut self, base: &Path) {
        let fix = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        };
        if let Some(p) = self.learning.prior.as_mut() {
            fix(p);
        }
        if let Some(p) = self.pose.iceoryx2_config.as_mut() {
            fix(p);
        }
        fix(&mut self.state.dir);
        fix(&mut self.control.socket);
    }
}
