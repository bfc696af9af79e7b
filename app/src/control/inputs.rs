//! The first stage of a tick: the input devices as the loop sees them. The
//! keyboard's latest sample (sent by the screen) and the external devices'
//! (gamepad, wireless joystick), each counted only while fresh. Two things
//! come out: what the devices' own buttons ask whether or not the deadman
//! is held (e-stop, segment toggle, segment switch), and the one sample in
//! force for motion (the freshest with the deadman held).

use crate::control::contract::{InputSample, SegmentSel};

/// What a device's buttons ask this tick, deadman or not.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ButtonAction {
    EStop,
    /// A toggle press, taken once per press.
    ToggleSegment,
    /// The segment switch's position.
    Segment(SegmentSel),
}

pub struct Inputs {
    keys: Option<InputSample>,
    external: Option<InputSample>,
    /// A sample older than this counts as none.
    timeout_us: u64,
    /// The sample whose segment toggle was taken.
    last_toggle_us: Option<u64>,
}

impl Inputs {
    #[must_use]
    pub fn new(timeout_us: u64) -> Self {
        Self {
            keys: None,
            external: None,
            timeout_us,
            last_toggle_us: None,
        }
    }

    /// The keyboard's state, as the screen last sent it.
    pub fn set_keys(&mut self, s: InputSample) {
        self.keys = Some(s);
    }

    /// The external devices' latest sample (gamepad, joystick).
    pub fn set_external(&mut self, s: Option<InputSample>) {
        self.external = s;
    }

    fn fresh(&self, now_us: u64) -> impl Iterator<Item = InputSample> + use<> {
        let timeout = self.timeout_us;
        [self.keys, self.external]
            .into_iter()
            .flatten()
            .filter(move |s| now_us.saturating_sub(s.t_us) <= timeout)
    }

    /// What the fresh samples' buttons ask, keyboard first, in the order
    /// they ask it (at most three a device).
    pub fn buttons(&mut self, now_us: u64) -> impl Iterator<Item = ButtonAction> + use<> {
        let mut asked = [None; 6];
        let mut n = 0;
        for s in self.fresh(now_us) {
            if s.estop {
                asked[n] = Some(ButtonAction::EStop);
                n += 1;
            }
            if s.toggle_segment && self.last_toggle_us != Some(s.t_us) {
                self.last_toggle_us = Some(s.t_us);
                asked[n] = Some(ButtonAction::ToggleSegment);
                n += 1;
            }
            if let Some(seg) = s.segment {
                asked[n] = Some(ButtonAction::Segment(seg));
                n += 1;
            }
        }
        asked.into_iter().flatten()
    }

    /// The sample in force for motion: the freshest with the deadman held.
    #[must_use]
    pub fn in_force(&self, now_us: u64) -> Option<InputSample> {
        self.fresh(now_us).filter(|s| s.deadman).max_by_key(|s| s.t_us)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::contract::InputSource;

    fn held(t_us: u64, source: InputSource) -> InputSample {
        InputSample {
            deadman: true,
            ..InputSample::idle(t_us, source)
        }
    }

    #[test]
    fn the_freshest_held_sample_is_in_force_and_a_stale_one_is_none() {
        let mut i = Inputs::new(100_000);
        assert_eq!(i.in_force(0), None);
        i.set_keys(held(1_000, InputSource::Keyboard));
        i.set_external(Some(held(2_000, InputSource::Gamepad)));
        assert_eq!(i.in_force(3_000).map(|s| s.source), Some(InputSource::Gamepad), "the freshest");
        assert_eq!(i.in_force(101_500).map(|s| s.source), Some(InputSource::Gamepad), "keys aged out");
        assert_eq!(i.in_force(102_001), None, "both older than 100 ms: no input");
        // a fresh sample without the deadman moves nothing
        i.set_external(Some(InputSample::idle(200_000, InputSource::Gamepad)));
        assert_eq!(i.in_force(200_000), None);
    }

    #[test]
    fn buttons_act_without_the_deadman_and_a_toggle_once_per_press() {
        let mut i = Inputs::new(100_000);
        i.set_external(Some(InputSample {
            estop: true,
            toggle_segment: true,
            segment: Some(SegmentSel::Proximal),
            ..InputSample::idle(1_000, InputSource::Joystick)
        }));
        let asked: Vec<_> = i.buttons(1_000).collect();
        assert_eq!(
            asked,
            [
                ButtonAction::EStop,
                ButtonAction::ToggleSegment,
                ButtonAction::Segment(SegmentSel::Proximal)
            ]
        );
        // the same sample again: its toggle was taken
        let again: Vec<_> = i.buttons(1_500).collect();
        assert_eq!(again, [ButtonAction::EStop, ButtonAction::Segment(SegmentSel::Proximal)]);
        // stale: nothing
        assert_eq!(i.buttons(200_000).count(), 0);
    }
}
