//! The state table of `docs/protocol.md` (§6) is what the simulated unit
//! does: every row, read from the document, is driven through a unit.

use dissector_device::protocol::*;
use dissector_device::sim::{SimConfig, SimUnit};

/// A console by hand: the handshake, then commands in its session.
struct Console {
    seq: u16,
    session: u32,
    rx: StreamDecoder,
}

impl Console {
    fn connect(unit: &mut SimUnit) -> Self {
        unit.receive(&encode_command(0, 0, &Command::Hello { nonce: 42 }));
        let mut c = Console {
            seq: 0,
            session: 0,
            rx: StreamDecoder::new(),
        };
        let f = c.reports(unit).into_iter().next().expect("HelloReply");
        c.session = f.session;
        c
    }
    fn send(&mut self, unit: &mut SimUnit, cmd: &Command) {
        self.seq = self.seq.wrapping_add(1);
        unit.receive(&encode_command(self.seq, self.session, cmd));
    }
    fn reports(&mut self, unit: &mut SimUnit) -> Vec<Frame<Report>> {
        let bytes = unit.take_output();
        let mut out = Vec::new();
        self.rx
            .push(&bytes, |f| out.push(decode_report(f.expect("a frame")).expect("a report")));
        out
    }
}

fn command(name: &str) -> Command {
    let hold = MotorTarget {
        position_counts: 0,
        max_velocity_cps: 1000,
    };
    match name {
        "Heartbeat" => Command::Heartbeat,
        "Enable" => Command::Enable,
        "Disable" => Command::Disable,
        "EStop" => Command::EStop,
        "ResetEStop" => Command::ResetEStop,
        "MotorTargets" => Command::MotorTargets([hold; 6]),
        "Home" => Command::Home {
            axis: 0,
            target: MotorTarget {
                position_counts: 1_000_000,
                max_velocity_cps: 1000,
            },
        },
        "MarkReferenced" => Command::MarkReferenced,
        other => panic!("the table names an unknown command {other:?}"),
    }
}

fn state(name: &str) -> UnitState {
    match name {
        "Idle" => UnitState::Idle,
        "Enabled" => UnitState::Enabled,
        "Homing" => UnitState::Homing,
        "EStopped" => UnitState::EStopped,
        "Faulted" => UnitState::Faulted,
        other => panic!("the table names an unknown state {other:?}"),
    }
}

/// A unit in `want`, and its console.
fn unit_in(want: UnitState) -> (SimUnit, Console) {
    let mut u = SimUnit::calibrated(SimConfig::default(), 3);
    let mut c = Console::connect(&mut u);
    match want {
        UnitState::Idle => {}
        UnitState::Enabled => c.send(&mut u, &Command::Enable),
        UnitState::Homing => {
            c.send(&mut u, &Command::Enable);
            c.send(&mut u, &command("Home"));
        }
        UnitState::EStopped => c.send(&mut u, &Command::EStop),
        UnitState::Faulted => {
            // the watchdog: enabled, then silent for longer than 100 ms
            c.send(&mut u, &Command::Enable);
            u.advance(110_000);
        }
    }
    assert_eq!(u.state(), want, "set-up");
    c.reports(&mut u);
    (u, c)
}

/// The reply a row names: `-`, `Nack N` or `HomeResult N`.
fn reply_of(reports: &[Frame<Report>]) -> String {
    let replies: Vec<String> = reports
        .iter()
        .filter_map(|f| match f.message {
            Report::Nack { reason, .. } => Some(format!("Nack {reason}")),
            Report::HomeResult { outcome, .. } => Some(format!("HomeResult {outcome}")),
            _ => None,
        })
        .collect();
    match replies.as_slice() {
        [] => "-".into(),
        [one] => one.clone(),
        many => panic!("more than one reply: {many:?}"),
    }
}

#[test]
fn the_documented_state_table_is_what_the_unit_does() {
    let doc = include_str!("../../docs/protocol.md");
    let section = doc.split("## 6. State table").nth(1).expect("§6 in docs/protocol.md");
    let section = section.split("\n## ").next().unwrap_or(section);
    let rows: Vec<Vec<&str>> = section
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| state") && !l.starts_with("|---"))
        .map(|l| l.trim_matches('|').split('|').map(str::trim).collect())
        .collect();
    assert_eq!(rows.len(), 5 * 8, "a row for every state and command");
    let mut seen = std::collections::BTreeSet::new();
    for row in &rows {
        let [from, cmd, to, reply] = row.as_slice() else {
            panic!("a row of four cells: {row:?}")
        };
        assert!(seen.insert((*from, *cmd)), "{from} × {cmd} twice");
        let (mut u, mut c) = unit_in(state(from));
        c.send(&mut u, &command(cmd));
        let got = (u.state(), reply_of(&c.reports(&mut u)));
        assert_eq!(got, (state(to), (*reply).to_owned()), "{from} × {cmd}");
    }
}
