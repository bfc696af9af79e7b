//! What a render pass costs the GPU, from the adapter's own timestamps
//! (where it has them: `wgpu::Features::TIMESTAMP_QUERY`, which the
//! screen asks for when the adapter offers it; lavapipe does).
//!
//! A pass writes a timestamp at its start and at its end; after it, the two
//! are resolved into a buffer and copied to one of three read-back buffers.
//! The read-back is mapped once the frame that carries it is submitted (at
//! the next frame's `prepare`), and read when the map completes: a figure
//! arrives two or three frames late and never waits on the GPU. With every
//! read-back still on its way, a pass goes untimed.

use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};

/// Read-backs in flight at most.
const SLOTS: usize = 3;
/// A read-back's state, as its map callback leaves it.
const FREE: u8 = 0;
const ENCODED: u8 = 1;
const MAPPING: u8 = 2;
const MAPPED: u8 = 3;
const FAILED: u8 = 4;

struct Slot {
    readback: wgpu::Buffer,
    state: Arc<AtomicU8>,
}

pub struct PassTimer {
    queries: wgpu::QuerySet,
    resolve: wgpu::Buffer,
    slots: Vec<Slot>,
    /// Nanoseconds a timestamp tick.
    period_ns: f64,
    /// The slot the pass being encoded writes.
    writing: Option<usize>,
    /// Passes measured since last taken, ms.
    measured_ms: Vec<f64>,
}

impl PassTimer {
    /// A timer, if the device can write timestamps in passes.
    #[must_use]
    pub fn new(device: &wgpu::Device, label: &str) -> Option<Self> {
        if !device.features().contains(wgpu::Features::TIMESTAMP_QUERY) {
            return None;
        }
        let queries = device.create_query_set(&wgpu::QuerySetDescriptor {
            label: Some(label),
            ty: wgpu::QueryType::Timestamp,
            count: 2 * SLOTS as u32,
        });
        let resolve = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: wgpu::QUERY_RESOLVE_BUFFER_ALIGNMENT * SLOTS as u64,
            usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let slots = (0..SLOTS)
            .map(|_| Slot {
                readback: device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(label),
                    size: 16,
                    usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
                    mapped_at_creation: false,
                }),
                state: Arc::new(AtomicU8::new(FREE)),
            })
            .collect();
        Some(Self {
            queries,
            resolve,
            slots,
            period_ns: 1.0,
            writing: None,
            measured_ms: Vec::new(),
        })
    }

    /// The timestamp writes of the next pass (none while every read-back
    /// is on its way): call [`Self::end`] after that pass.
    pub fn begin(&mut self) -> Option<wgpu::RenderPassTimestampWrites<'_>> {
        let k = self.slots.iter().position(|s| s.state.load(Ordering::Acquire) == FREE)?;
        self.writing = Some(k);
        Some(wgpu::RenderPassTimestampWrites {
            query_set: &self.queries,
            beginning_of_pass_write_index: Some(2 * k as u32),
            end_of_pass_write_index: Some(2 * k as u32 + 1),
        })
    }

    /// After the timed pass: its two timestamps into the slot's read-back.
    pub fn end(&mut self, encoder: &mut wgpu::CommandEncoder) {
        let Some(k) = self.writing.take() else { return };
        let offset = wgpu::QUERY_RESOLVE_BUFFER_ALIGNMENT * k as u64;
        encoder.resolve_query_set(&self.queries, 2 * k as u32..2 * k as u32 + 2, &self.resolve, offset);
        encoder.copy_buffer_to_buffer(&self.resolve, offset, &self.slots[k].readback, 0, 16);
        self.slots[k].state.store(ENCODED, Ordering::Release);
    }

    /// At a frame's start (the frames before it submitted): maps what they
    /// carried, reads what is mapped.
    pub fn collect(&mut self, device: &wgpu::Device, queue: &wgpu::Queue) {
        self.period_ns = f64::from(queue.get_timestamp_period());
        for s in &self.slots {
            match s.state.load(Ordering::Acquire) {
                ENCODED => {
                    s.state.store(MAPPING, Ordering::Release);
                    let state = Arc::clone(&s.state);
                    s.readback.map_async(wgpu::MapMode::Read, .., move |r| {
                        state.store(if r.is_ok() { MAPPED } else { FAILED }, Ordering::Release);
                    });
                }
                MAPPED => {
                    if let Ok(data) = s.readback.slice(..).get_mapped_range() {
                        let stamp = |i: usize| {
                            let mut b = [0u8; 8];
                            b.copy_from_slice(&data[i * 8..i * 8 + 8]);
                            u64::from_le_bytes(b)
                        };
                        let ticks = stamp(1).saturating_sub(stamp(0));
                        // a stamp pair the adapter did not write reads as 0
                        if ticks > 0 {
                            self.measured_ms.push(ticks as f64 * self.period_ns * 1e-6);
                        }
                    }
                    s.readback.unmap();
                    s.state.store(FREE, Ordering::Release);
                }
                FAILED => s.state.store(FREE, Ordering::Release),
                _ => {}
            }
        }
        // the map callbacks run when the device is polled
        let _ = device.poll(wgpu::PollType::Poll);
    }

    /// The passes measured since the last call, ms.
    pub fn take_ms(&mut self) -> Vec<f64> {
        std::mem::take(&mut self.measured_ms)
    }
}

/// The two paint callbacks' costs over a stretch of frames (the frame
/// statistics), kept in egui's callback resources: each callback's
/// `prepare` adds to it.
#[derive(Debug, Default)]
pub struct CallbackCosts {
    pub view3d: Costs,
    pub endoscope: Costs,
}

#[derive(Debug, Default)]
pub struct Costs {
    /// GPU time of each pass drawn, from its timestamps, ms.
    pub gpu_ms: Vec<f64>,
    /// GPU time read back since the frame budget last took it, ms.
    pending_gpu_ms: f64,
    /// CPU time to encode each pass, ms.
    pub cpu_ms: Vec<f64>,
    /// The adapter writes timestamps.
    pub timestamps: bool,
}

fn median_p90(v: &mut [f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some((v[v.len() / 2], v[(v.len() * 9 / 10).min(v.len() - 1)]))
}

impl CallbackCosts {
    /// What both views' passes read back since the last call cost the GPU,
    /// ms (for the frame budget, once a frame); `None` when the adapter
    /// writes no timestamps.
    pub fn take_gpu_ms(&mut self) -> Option<f64> {
        let ms = self.view3d.pending_gpu_ms + self.endoscope.pending_gpu_ms;
        self.view3d.pending_gpu_ms = 0.0;
        self.endoscope.pending_gpu_ms = 0.0;
        (self.view3d.timestamps || self.endoscope.timestamps).then_some(ms)
    }
}

/// Passes kept for a summary at most (a minute and more at 60 frames a
/// second): without `--frame-stats` nobody asks for one, and the figures
/// must not grow for as long as the console runs.
pub const KEPT: usize = 4096;

impl Costs {
    /// One frame's figures: the passes its timer read back (none without
    /// timestamps), and the CPU time to encode this frame's pass, if drawn.
    /// Past [`KEPT`] figures, the older half goes.
    pub fn record(&mut self, gpu_ms: Option<Vec<f64>>, cpu_ms: Option<f64>) {
        self.timestamps = gpu_ms.is_some();
        let gpu_ms = gpu_ms.unwrap_or_default();
        self.pending_gpu_ms += gpu_ms.iter().sum::<f64>();
        self.gpu_ms.extend(gpu_ms);
        self.cpu_ms.extend(cpu_ms);
        for v in [&mut self.gpu_ms, &mut self.cpu_ms] {
            if v.len() > KEPT {
                v.drain(..v.len() - KEPT / 2);
            }
        }
    }

    /// In words, then cleared for the next stretch.
    pub fn summary(&mut self) -> String {
        let n = self.cpu_ms.len();
        let cpu =
            median_p90(&mut self.cpu_ms).map_or_else(|| "not drawn".to_owned(), |(m, p)| format!("encode {m:.2} ms (p90 {p:.2}) CPU"));
        let gpu = match median_p90(&mut self.gpu_ms) {
            Some((m, p)) => format!("GPU {m:.1} ms (p90 {p:.1}), "),
            None if self.timestamps => String::new(),
            None => "no GPU timestamps on this adapter, ".to_owned(),
        };
        self.gpu_ms.clear();
        self.cpu_ms.clear();
        if n == 0 {
            return cpu;
        }
        format!("{n} drawn, {gpu}{cpu}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_summary_gives_median_and_p90_and_clears() {
        let mut c = Costs {
            gpu_ms: (1..=10).map(f64::from).collect(),
            cpu_ms: vec![0.5; 10],
            timestamps: true,
            ..Costs::default()
        };
        assert_eq!(c.summary(), "10 drawn, GPU 6.0 ms (p90 10.0), encode 0.50 ms (p90 0.50) CPU");
        assert_eq!(c.summary(), "not drawn");
        let mut none = Costs {
            cpu_ms: vec![0.25],
            ..Costs::default()
        };
        assert_eq!(
            none.summary(),
            "1 drawn, no GPU timestamps on this adapter, encode 0.25 ms (p90 0.25) CPU"
        );
    }

    /// Without `--frame-stats` no summary is asked for: an hour of frames
    /// keeps at most [`KEPT`] figures, the newest.
    #[test]
    fn figures_never_asked_for_do_not_grow() {
        let mut c = Costs::default();
        for k in 0..60 * 60 * 60 {
            c.record(Some(vec![f64::from(k)]), Some(f64::from(k)));
        }
        assert!(c.gpu_ms.len() <= KEPT && c.cpu_ms.len() <= KEPT && c.cpu_ms.len() >= KEPT / 2);
        assert_eq!(c.gpu_ms.last(), Some(&f64::from(60 * 60 * 60 - 1)));
    }

    /// The frame budget takes what both views' passes cost since it last
    /// asked, once; nothing without timestamps.
    #[test]
    fn the_budget_takes_the_views_gpu_time_once() {
        let mut c = CallbackCosts::default();
        assert_eq!(c.take_gpu_ms(), None, "no timestamps yet");
        c.view3d.record(Some(vec![1.5, 0.5]), Some(0.2));
        c.endoscope.record(Some(vec![2.0]), None);
        assert_eq!(c.take_gpu_ms(), Some(4.0));
        assert_eq!(c.take_gpu_ms(), Some(0.0), "taken");
        let mut none = CallbackCosts::default();
        none.view3d.record(None, Some(0.2));
        assert_eq!(none.take_gpu_ms(), None);
    }
}
