//! The one tick loop every flight runs through: `talus fly` on a real link, `talus demo`, the HIL rig,
//! the SITL scenarios in simulated time and the replay of a recording. Each tick: the bytes that
//! arrived go to the companion, a frame is asked of the camera when one is due, the frames that came
//! are handed over, the companion is polled, and what it sends goes out (and into the recording).
//!
//! What differs between those runs sits behind two seams: the [`Port`] (what the companion's bytes
//! travel over: a [`Link`], a simulated vehicle, a recording) and the [`FrameFeed`] (a camera on its
//! own thread, a source captured in step with simulated time, recorded frames).

use crate::companion::{Companion, Event};
use crate::link::Link;
use crate::record::{self, Recorder};
use anyhow::Result;
use std::sync::Arc;
use std::sync::mpsc;
use talus_data::Micros;
use talus_data::source::{CapturedFrame, Clock, DepthSource, FrameRequest, VehiclePose};

/// What the companion's bytes travel over.
pub trait Port {
    /// Bytes that arrived by `now_us`.
    fn recv(&mut self, now: Micros) -> Vec<u8>;
    /// One frame the companion sends at `now_us`.
    fn send(&mut self, now: Micros, frame: &[u8]);
    /// Log lines since the last call (a link reopening, say).
    fn take_log(&mut self) -> Vec<String> {
        Vec::new()
    }
    /// After each tick, what the companion did: a simulated vehicle checks and scripts against it.
    fn after_tick(&mut self, _now: Micros, _companion: &Companion, _events: &[Event]) {}
    /// The far side has finished (a scenario reached its end).
    fn finished(&self, _now: Micros) -> bool {
        false
    }
}

impl Port for Link {
    fn recv(&mut self, _now: Micros) -> Vec<u8> {
        Link::recv(self)
    }
    fn send(&mut self, _now: Micros, frame: &[u8]) {
        Link::send(self, frame)
    }
    fn take_log(&mut self) -> Vec<String> {
        Link::take_log(self)
    }
}

/// Where frames come from, and when they arrive.
pub trait FrameFeed {
    /// A frame is due: ask for one.
    fn request(&mut self, req: FrameRequest);
    /// Frames that arrived by `now_us`, oldest first.
    fn ready(&mut self, now: Micros) -> Vec<CapturedFrame>;
    /// Log lines since the last call (the camera failing, say).
    fn take_log(&mut self) -> Vec<String> {
        Vec::new()
    }
    /// What the source said the operator should hear since the last call (a camera lost, back).
    fn take_news(&mut self) -> Vec<String> {
        Vec::new()
    }
}

/// What the camera thread hands over.
enum Fed {
    Frame(CapturedFrame),
    News(String),
    Ended(String),
}

/// A camera on its own thread (real time): frames arrive when they are ready, never a backlog.
pub struct ThreadedFeed {
    req_tx: mpsc::Sender<FrameRequest>,
    rx: mpsc::Receiver<Fed>,
    log: Vec<String>,
    news: Vec<String>,
}

impl ThreadedFeed {
    pub fn start(mut source: Box<dyn DepthSource>, clock: Arc<dyn Clock>) -> Self {
        let (req_tx, req_rx) = mpsc::channel::<FrameRequest>();
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            while let Ok(mut req) = req_rx.recv() {
                // A camera delivers its latest frame, never a backlog: skip requests we fell behind on.
                while let Ok(newer) = req_rx.try_recv() {
                    req = newer;
                }
                let got = source.capture(&req, &*clock);
                for n in source.take_news() {
                    let _ = tx.send(Fed::News(n));
                }
                let sent = match got {
                    Ok(Some(f)) => tx.send(Fed::Frame(f)).is_ok(),
                    Ok(None) => true,
                    Err(e) => {
                        let _ = tx.send(Fed::Ended(format!("camera {}: {e}; no more frames", source.label())));
                        false
                    }
                };
                if !sent {
                    break;
                }
            }
        });
        Self { req_tx, rx, log: Vec::new(), news: Vec::new() }
    }
}

impl FrameFeed for ThreadedFeed {
    fn request(&mut self, req: FrameRequest) {
        let _ = self.req_tx.send(req);
    }
    fn ready(&mut self, _now: Micros) -> Vec<CapturedFrame> {
        let mut out = Vec::new();
        while let Ok(r) = self.rx.try_recv() {
            match r {
                Fed::Frame(f) => out.push(f),
                Fed::News(n) => self.news.push(n),
                Fed::Ended(e) => self.log.push(e),
            }
        }
        out
    }
    fn take_log(&mut self) -> Vec<String> {
        std::mem::take(&mut self.log)
    }
    fn take_news(&mut self) -> Vec<String> {
        std::mem::take(&mut self.news)
    }
}

/// A source captured in step with the loop (simulated time): the frame asked for at a tick is handed
/// over at that tick.
pub struct InlineFeed {
    source: Box<dyn DepthSource>,
    clock: Arc<dyn Clock>,
    pending: Vec<CapturedFrame>,
    log: Vec<String>,
    ended: bool,
}

impl InlineFeed {
    pub fn new(source: Box<dyn DepthSource>, clock: Arc<dyn Clock>) -> Self {
        Self { source, clock, pending: Vec::new(), log: Vec::new(), ended: false }
    }
}

impl FrameFeed for InlineFeed {
    fn request(&mut self, req: FrameRequest) {
        if self.ended {
            return;
        }
        match self.source.capture(&req, &*self.clock) {
            Ok(Some(f)) => self.pending.push(f),
            Ok(None) => {}
            Err(e) => {
                self.ended = true;
                self.log.push(format!("camera {}: {e}; no more frames", self.source.label()));
            }
        }
    }
    fn ready(&mut self, _now: Micros) -> Vec<CapturedFrame> {
        std::mem::take(&mut self.pending)
    }
    fn take_log(&mut self) -> Vec<String> {
        std::mem::take(&mut self.log)
    }
    fn take_news(&mut self) -> Vec<String> {
        self.source.take_news()
    }
}

/// The companion, its frame feed and its recording, one tick at a time.
pub struct Runner {
    pub companion: Companion,
    feed: Box<dyn FrameFeed>,
    frame_period_us: u64,
    next_frame: Micros,
    recorder: Option<Recorder>,
    log: Vec<String>,
}

impl Runner {
    /// A runner whose first tick is `t0_us`, asking for a frame every `1 / rate_hz` seconds.
    pub fn new(
        mut companion: Companion,
        feed: Box<dyn FrameFeed>,
        rate_hz: f64,
        t0: Micros,
        recorder: Option<Recorder>,
    ) -> Self {
        companion.keep_inbound = recorder.is_some();
        let frame_period_us = (1e6 / rate_hz) as u64;
        Self { companion, feed, frame_period_us, next_frame: t0, recorder, log: Vec::new() }
    }

    /// Log lines of the port and the feed since the last call.
    pub fn take_log(&mut self) -> Vec<String> {
        std::mem::take(&mut self.log)
    }

    /// One tick at `t`: what came in is handed over, the companion polled, its bytes sent; returns the
    /// companion's events of the tick.
    pub fn tick(&mut self, t: Micros, port: &mut dyn Port) -> Result<Vec<Event>> {
        let comp = &mut self.companion;
        let mut outs = Vec::new();
        let bytes = port.recv(t);
        if !bytes.is_empty() {
            outs.extend(comp.on_bytes(t, &bytes));
        }
        if t >= self.next_frame {
            self.next_frame = self.next_frame.plus_us(self.frame_period_us);
            let pose = match (comp.vehicle.position, comp.vehicle.attitude) {
                (Some(p), Some(a)) => {
                    Some(VehiclePose { ned_m: p.value.ned_m.map(f64::from), attitude_rad: a.value.map(f64::from) })
                }
                _ => None,
            };
            self.feed.request(FrameRequest { at: t, pose });
        }
        let frames = self.feed.ready(t);
        for n in self.feed.take_news() {
            // Said to the pilot too: a camera that drops out takes the measurement with it.
            self.log.push(n.clone());
            self.companion.warn(n);
        }
        for f in frames {
            // The companion sees exactly what a recording keeps.
            let q = record::quantize(&f.depth_m);
            // A frame without any depth (on the ground, lens covered) tells the companion nothing and
            // changes none of its outputs; leaving it out keeps the recording a readable dataset.
            if q.iter().all(|&v| v == 0) {
                continue;
            }
            self.record(|r| r.frame(t, f.captured, &q, f.rgb.as_deref()));
            outs.extend(self.companion.on_frame(t, f.captured, &record::dequantize(&q), f.rgb.as_deref()));
        }
        let comp = &mut self.companion;
        outs.extend(comp.poll(t));
        let inbound = comp.take_inbound();
        self.record(|r| {
            for i in &inbound {
                r.mavlink(i.at, &i.raw)?;
            }
            outs.iter().try_for_each(|o| r.mavlink(t, o))
        });
        let comp = &mut self.companion;
        for o in &outs {
            port.send(t, o);
        }
        self.log.extend(port.take_log());
        self.log.extend(self.feed.take_log());
        let events = comp.take_events();
        self.record(|r| {
            for ev in &events {
                match ev {
                    Event::Report(rep) => r.report(rep)?,
                    Event::Pattern(p) => r.pattern(p)?,
                    Event::Hover(h) => r.hover(h)?,
                    _ => {}
                }
            }
            r.flush()
        });
        port.after_tick(t, &self.companion, &events);
        Ok(events)
    }

    /// Writes to the recording, if there is one. A recording that cannot be written (a full card, a
    /// pulled USB stick) is stopped with a warning to the ground station; the flight goes on.
    fn record(&mut self, what: impl FnOnce(&mut Recorder) -> Result<()>) {
        let Some(r) = self.recorder.as_mut() else { return };
        if let Err(e) = what(r) {
            self.recorder = None;
            self.companion.keep_inbound = false;
            self.log.push(format!("recording stopped: {e:#}"));
            self.companion.warn("talus: recording stopped (write failed); flying on");
        }
    }

    /// Ends the recording (if any) with `last_tick_us` as the last tick processed.
    pub fn finish(self, last_tick: Micros) -> Result<()> {
        match self.recorder {
            Some(r) => r.finish(last_tick),
            None => Ok(()),
        }
    }
}
