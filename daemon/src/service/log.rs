//! Where the daemon's log goes: journald's native protocol when stderr is the journal (every
//! line with its priority and the tracing fields as journal fields: `journalctl -p warning`,
//! `journalctl LIMB=2`), else text on stderr.
//!
//! "stderr is the journal" is systemd's rule (sd_journal_stream_fd, systemd.exec's
//! `$JOURNAL_STREAM`): the variable holds `DEVICE:INODE` of the stream systemd connected, and
//! only when stderr is still that file (not redirected by a wrapper or a shell) does the
//! process talk to journald directly.

use std::ffi::OsStr;
use tracing_journald::{Priority, PriorityMappings};

/// Whether `$JOURNAL_STREAM` (`journal_stream`) names the file stderr is (`stderr`: its device
/// and inode, None if it cannot be looked at).
pub fn stderr_is_journal(journal_stream: Option<&OsStr>, stderr: Option<(u64, u64)>) -> bool {
    let (Some(value), Some((dev, ino))) = (journal_stream.and_then(OsStr::to_str), stderr) else {
        return false;
    };
    let Some((d, i)) = value.split_once(':') else {
        return false;
    };
    d.parse::<u64>() == Ok(dev) && i.parse::<u64>() == Ok(ino)
}

/// stderr's device and inode.
pub fn stderr_dev_ino() -> Option<(u64, u64)> {
    use std::os::fd::AsFd;
    use std::os::unix::fs::MetadataExt;
    let fd = std::io::stderr().as_fd().try_clone_to_owned().ok()?;
    let meta = std::fs::File::from(fd).metadata().ok()?;
    Some((meta.dev(), meta.ino()))
}

/// The journal's priorities: syslog's usual meaning (info is 6, informational, not
/// tracing-journald's default of 5, notice), so `-p notice` stays for what needs a look.
pub fn priorities() -> PriorityMappings {
    PriorityMappings {
        error: Priority::Error,
        warn: Priority::Warning,
        info: Priority::Informational,
        debug: Priority::Debug,
        trace: Priority::Debug,
    }
}

/// The journald layer: fields without a prefix (`limb` is `LIMB`, as `journalctl LIMB=2`
/// expects; tracing-journald upper-cases the names), the priorities above, `softgaitd` as the
/// syslog identifier, and each event's fields also written into its MESSAGE
/// ([`FieldsInMessage`]). Fails when journald's socket cannot be reached.
pub fn journald_layer() -> std::io::Result<FieldsInMessage<tracing_journald::Layer>> {
    Ok(FieldsInMessage(
        tracing_journald::layer()?
            .with_field_prefix(None)
            .with_priority_mappings(priorities())
            .with_syslog_identifier("softgaitd".into()),
    ))
}

/// Gives the inner layer each event with its fields appended to the message as the text log
/// writes them (`limb fault: ... limb=3 cause="..."`), the fields themselves unchanged.
/// journalctl shows only MESSAGE by default: without this, `error = %e` and every other detail
/// would be visible only with `-o verbose`.
pub struct FieldsInMessage<L>(pub L);

impl<S, L> tracing_subscriber::Layer<S> for FieldsInMessage<L>
where
    S: tracing::Subscriber,
    L: tracing_subscriber::Layer<S>,
{
    fn on_register_dispatch(&self, subscriber: &tracing::Dispatch) {
        self.0.on_register_dispatch(subscriber)
    }
    fn on_layer(&mut self, subscriber: &mut S) {
        self.0.on_layer(subscriber)
    }
    fn register_callsite(
        &self,
        metadata: &'static tracing::Metadata<'static>,
    ) -> tracing::subscriber::Interest {
        self.0.register_callsite(metadata)
    }
    fn enabled(
        &self,
        metadata: &tracing::Metadata<'_>,
        ctx: tracing_subscriber::layer::Context<'_, S>,
    ) -> bool {
        self.0.enabled(metadata, ctx)
    }
    fn on_new_span(
        &self,
        attrs: &tracing::span::Attributes<'_>,
        id: &tracing::span::Id,
        ctx: tracing_subscriber::layer::Context<'_, S>,
    ) {
        self.0.on_new_span(attrs, id, ctx)
    }
    fn on_record(
        &self,
        id: &tracing::span::Id,
        values: &tracing::span::Record<'_>,
        ctx: tracing_subscriber::layer::Context<'_, S>,
    ) {
        self.0.on_record(id, values, ctx)
    }
    fn on_enter(&self, id: &tracing::span::Id, ctx: tracing_subscriber::layer::Context<'_, S>) {
        self.0.on_enter(id, ctx)
    }
    fn on_exit(&self, id: &tracing::span::Id, ctx: tracing_subscriber::layer::Context<'_, S>) {
        self.0.on_exit(id, ctx)
    }
    fn on_close(&self, id: tracing::span::Id, ctx: tracing_subscriber::layer::Context<'_, S>) {
        self.0.on_close(id, ctx)
    }
    fn on_event(&self, event: &tracing::Event<'_>, ctx: tracing_subscriber::layer::Context<'_, S>) {
        let meta = event.metadata();
        let fields = meta.fields();
        let mut got = Recorded {
            raw: vec![None; fields.len()],
            message: String::new(),
            rest: String::new(),
        };
        event.record(&mut got);
        if got.rest.is_empty() || fields.field("message").is_none() {
            return self.0.on_event(event, ctx);
        }
        let message = format!("{}{}", got.message, got.rest);
        let message: &str = message.trim_start();
        let values: Vec<Option<&dyn tracing::Value>> = fields
            .iter()
            .map(|f| {
                if f.name() == "message" {
                    Some(&message as &dyn tracing::Value)
                } else {
                    got.raw
                        .get(f.index())
                        .and_then(Option::as_ref)
                        .map(|v| v as &dyn tracing::Value)
                }
            })
            .collect();
        let set = fields.value_set_all(&values);
        self.0.on_event(&tracing::Event::new(meta, &set), ctx)
    }
}

/// An event's values: each field's as the journal gets it (by the field's index), the message,
/// and the other fields as ` name=value` (strings quoted, as the text log has them).
struct Recorded {
    raw: Vec<Option<String>>,
    message: String,
    rest: String,
}

impl tracing::field::Visit for Recorded {
    fn record_str(&mut self, f: &tracing::field::Field, v: &str) {
        if f.name() == "message" {
            self.message = v.to_string();
        } else {
            use std::fmt::Write;
            let _ = write!(self.rest, " {}={v:?}", f.name());
        }
        if let Some(slot) = self.raw.get_mut(f.index()) {
            *slot = Some(v.to_string());
        }
    }
    fn record_debug(&mut self, f: &tracing::field::Field, v: &dyn std::fmt::Debug) {
        let text = format!("{v:?}");
        if f.name() == "message" {
            self.message = text.clone();
        } else {
            use std::fmt::Write;
            let _ = write!(self.rest, " {}={text}", f.name());
        }
        if let Some(slot) = self.raw.get_mut(f.index()) {
            *slot = Some(text);
        }
    }
}

/// Where the log went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogTarget {
    Journald,
    /// stderr is the journal but its socket was not reachable: text, as journald's stream reads.
    JournalStream,
    Stderr,
}

/// Installs the global subscriber with `filter`: journald when stderr is the journal, else
/// stderr (colours only on a terminal; no timestamps when the journal reads the stream, which
/// adds its own). Returns where the log goes and, if journald was wanted but not reachable, why.
pub fn init(filter: tracing_subscriber::EnvFilter) -> (LogTarget, Option<std::io::Error>) {
    use std::io::IsTerminal;
    use tracing_subscriber::layer::SubscriberExt;
    use tracing_subscriber::util::SubscriberInitExt;
    let journal = stderr_is_journal(
        std::env::var_os("JOURNAL_STREAM").as_deref(),
        stderr_dev_ino(),
    );
    let mut why = None;
    if journal {
        match journald_layer() {
            Ok(layer) => {
                tracing_subscriber::registry()
                    .with(filter)
                    .with(layer)
                    .init();
                return (LogTarget::Journald, None);
            }
            Err(e) => why = Some(e),
        }
    }
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal());
    // A stream journald reads (ours, or a parent's) wants neither timestamps nor colours.
    if journal || std::env::var_os("JOURNAL_STREAM").is_some() {
        builder.without_time().with_ansi(false).init();
        (LogTarget::JournalStream, why)
    } else {
        builder.init();
        (LogTarget::Stderr, why)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_journal_is_used_only_when_the_stream_is_stderr_itself() {
        let is = |v: Option<&str>, s| stderr_is_journal(v.map(OsStr::new), s);
        assert!(is(Some("8:1234"), Some((8, 1234))));
        // Redirected (`softgaitd 2>log` in a unit): another file, text to it.
        assert!(!is(Some("8:1234"), Some((8, 1235))));
        assert!(!is(Some("9:1234"), Some((8, 1234))));
        // Not started by systemd, or a stderr that cannot be looked at.
        assert!(!is(None, Some((8, 1234))));
        assert!(!is(Some("8:1234"), None));
        // Malformed values are not the journal.
        for bad in ["", "8", "8:", ":1234", "8:1234:5", "x:1", "8:-1", " 8:1234"] {
            assert!(!is(Some(bad), Some((8, 1234))), "{bad:?}");
        }
    }

    #[test]
    fn this_process_stderr_matches_its_own_device_and_inode() {
        let (dev, ino) = stderr_dev_ino().unwrap();
        let v = format!("{dev}:{ino}");
        assert!(stderr_is_journal(Some(OsStr::new(&v)), stderr_dev_ino()));
    }

    #[test]
    fn warnings_are_warning_errors_error_and_info_informational() {
        let p = priorities();
        assert_eq!(p.error as u8, b'3');
        assert_eq!(p.warn as u8, b'4');
        assert_eq!(p.info as u8, b'6');
        assert_eq!(p.debug as u8, b'7');
    }
}
