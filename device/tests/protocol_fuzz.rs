//! The decoder against over a million random and mutated frames: it never
//! panics, and it never accepts a corrupted frame (one that decodes to
//! anything but the message that was sent).

use dissector_device::protocol::*;

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

fn sample_messages(rng: &mut Rng) -> Vec<Result<Command, Report>> {
    let t = |rng: &mut Rng| MotorTarget {
        position_counts: rng.next() as i32,
        max_velocity_cps: rng.next() as u32,
    };
    let telemetry = Telemetry {
        unit_time_us: rng.next() as u32,
        state: UnitState::Homing,
        fault_bits: fault::HALL_MISSING,
        reason: reason::HALL_MISSING + 1,
        last_seq: rng.next() as u16,
        flags: flags::REFERENCED,
        motors: std::array::from_fn(|_| MotorTelemetry {
            motor_counts: rng.next() as i32,
            magnetic_counts: rng.next() as i32,
            magnetic_angle: (rng.next() as u16) & 0x3fff,
            magnitude: rng.next() as u16,
            diag: diag::OCF,
            current_ma: rng.next() as i16,
            state: 2,
        }),
        hall: [rng.next() as u16, rng.next() as u16],
    };
    vec![
        Ok(Command::Heartbeat),
        Ok(Command::EStop),
        Ok(Command::MotorTargets(std::array::from_fn(|_| t(rng)))),
        Ok(Command::Home { axis: 0, target: t(rng) }),
        Err(Report::Telemetry(telemetry)),
        Ok(Command::Hello { nonce: rng.next() }),
        Err(Report::HelloReply {
            protocol_version: 2,
            serial: serial("DSX-0042").unwrap(),
            firmware: [2, 1, 0],
            boot_id: rng.next() as u32 | 1,
            nonce: rng.next(),
            simulated: rng.next() & 1 == 0,
        }),
        Err(Report::Nack { seq: 77, reason: 2 }),
        Err(Report::HomeResult {
            axis: 1,
            outcome: home::FOUND,
            peak_counts: rng.next() as i32,
            amplitude: rng.next() as u16,
            samples: rng.next() as u16,
        }),
    ]
}

fn mutate(rng: &mut Rng, w: &mut Vec<u8>) {
    match rng.below(7) {
        0 | 1 => {
            // flip 1 to 8 bits
            for _ in 0..1 + rng.below(8) {
                let i = rng.below(w.len());
                w[i] ^= 1 << rng.below(8);
            }
        }
        2 => {
            let i = rng.below(w.len());
            w[i] = rng.next() as u8;
        }
        3 => {
            let i = rng.below(w.len() + 1);
            w.insert(i, rng.next() as u8);
        }
        4 => {
            let i = rng.below(w.len());
            w.remove(i);
        }
        5 => {
            let n = rng.below(w.len());
            w.truncate(n);
        }
        _ => {
            // swap two bytes
            let (i, j) = (rng.below(w.len()), rng.below(w.len()));
            w.swap(i, j);
        }
    }
}

#[test]
fn a_million_mutated_and_random_frames() {
    let mut rng = Rng(0xF022);
    let mut accepted_intact = 0u64;
    let mut rejected = 0u64;
    let mut total = 0u64;
    let mut stream = StreamDecoder::new();
    while total < 1_000_000 {
        for m in sample_messages(&mut rng) {
            let seq = rng.next() as u16;
            let session = rng.next() as u32;
            let wire = match &m {
                Ok(c) => encode_command(seq, session, c),
                Err(r) => encode_report(seq, session, r),
            };
            let mut bad = wire[..wire.len() - 1].to_vec();
            mutate(&mut rng, &mut bad);
            total += 1;
            // as a frame of each direction
            let as_cmd = decode_command(&bad);
            let as_rep = decode_report(&bad);
            for ok in [
                as_cmd.as_ref().ok().map(|f| (f.seq, f.session, Ok(f.message.clone()))),
                as_rep.as_ref().ok().map(|f| (f.seq, f.session, Err(f.message.clone()))),
            ]
            .into_iter()
            .flatten()
            {
                // accepted: only if it is the very message sent (a mutation
                // that changed nothing, such as swapping two equal bytes)
                assert_eq!(ok, (seq, session, m.clone()), "corrupted frame accepted: {bad:02x?}");
                accepted_intact += 1;
            }
            if as_cmd.is_err() && as_rep.is_err() {
                rejected += 1;
            }
            // and through the stream decoder, with its delimiter
            bad.push(0);
            for f in stream.commands(&bad).into_iter().flatten() {
                assert_eq!(Ok(f.message), m.clone());
            }
        }
        // pure noise, with and without delimiters
        let n = rng.below(300);
        let noise: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
        total += 1;
        let (c, r) = (decode_command(&noise), decode_report(&noise));
        assert!(c.is_err() && r.is_err(), "noise accepted: {noise:02x?}");
        rejected += 1;
        for f in stream.reports(&noise) {
            assert!(f.is_err(), "noise accepted as {f:?}");
        }
    }
    println!("{total} frames: {rejected} rejected, {accepted_intact} accepted unchanged");
    // every frame was either rejected or accepted as the very message sent
    assert_eq!(rejected + accepted_intact, total);
}
