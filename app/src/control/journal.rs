//! What the loop tells: the log the screen shows, and the records it hands
//! to the session's sink (never waiting for it). Every sentence of the loop
//! goes through [`Journal::say`], so the screen's log and the recording's
//! `/log` channel cannot disagree.

use crate::control::contract::{LogLine, Severity};
use crate::control::records::{LogRecord, Record, RecordSink};
use crate::control::ring::SharedRing;
use std::sync::Arc;

/// Log lines kept for the screen.
const LOG_LINES: usize = 200;

pub struct Journal {
    log: SharedRing<LogLine>,
    sink: Option<Box<dyn RecordSink>>,
}

impl Default for Journal {
    fn default() -> Self {
        Self {
            log: SharedRing::new(LOG_LINES),
            sink: None,
        }
    }
}

impl Journal {
    /// A line for the log (and the recording's `/log`).
    pub fn say(&mut self, t_us: u64, severity: Severity, text: String) {
        if let Some(s) = &self.sink {
            s.emit(Record::Log(LogRecord {
                t_us,
                severity: format!("{severity:?}"),
                text: text.clone(),
            }));
        }
        self.log.push(LogLine { t_us, severity, text });
    }

    /// Hands `r` to the sink, if the session is recorded.
    pub fn record(&self, r: Record) {
        if let Some(s) = &self.sink {
            s.emit(r);
        }
    }

    #[must_use]
    pub fn recording(&self) -> bool {
        self.sink.is_some()
    }

    pub fn set_sink(&mut self, sink: Option<Box<dyn RecordSink>>) {
        self.sink = sink;
    }

    /// The sink's latest sentence for the operator, once.
    #[must_use]
    pub fn take_notice(&self) -> Option<String> {
        self.sink.as_ref().and_then(|s| s.take_notice())
    }

    /// The log, oldest first.
    #[must_use]
    pub fn lines(&self) -> Arc<Vec<LogLine>> {
        self.log.shared()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    #[derive(Default, Clone)]
    struct Collect(Arc<Mutex<Vec<Record>>>);
    impl RecordSink for Collect {
        fn emit(&self, r: Record) {
            self.0.lock().unwrap().push(r);
        }
        fn take_notice(&self) -> Option<String> {
            Some("disk low".into())
        }
    }

    #[test]
    fn every_line_reaches_the_log_and_the_sink_alike() {
        let mut j = Journal::default();
        j.say(1, Severity::Info, "before the recording".into());
        assert_eq!(j.take_notice(), None);
        let sink = Collect::default();
        j.set_sink(Some(Box::new(sink.clone())));
        assert!(j.recording());
        j.say(2, Severity::Warning, "recorded".into());
        let lines = j.lines();
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[1].severity, Severity::Warning);
        let got = sink.0.lock().unwrap().clone();
        assert_eq!(
            got,
            vec![Record::Log(LogRecord {
                t_us: 2,
                severity: "Warning".into(),
                text: "recorded".into()
            })]
        );
        assert_eq!(j.take_notice().as_deref(), Some("disk low"));
        for k in 0..300 {
            j.say(3 + k, Severity::Info, format!("{k}"));
        }
        assert_eq!(j.lines().len(), LOG_LINES, "the screen's log is bounded");
    }
}
