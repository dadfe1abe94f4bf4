//! The vision worker: detection off the control path.
//!
//! A capture thread reads the [`FrameSource`] into a single-slot [`Mailbox`] (the newest
//! frame replaces an unprocessed one: latest frame wins); a detection thread takes the newest
//! frame, runs the [`VisionPipeline`] with the vehicle poses pushed by the control side, and
//! sends [`VisionEvent`]s through a bounded channel (an event the consumer has no room for is
//! dropped and counted, so nothing queues up). Frame buffers circulate between a fixed pool of
//! three (capture, mailbox, detection): no per-frame allocation.

use super::detector::SearchKind;
use super::error::VisionError;
use super::frame::Frame;
use super::gate::PlatformPrior;
use super::history::{PoseHistory, VehiclePose};
use super::pipeline::{VisionDemand, VisionOutput, VisionPipeline};
use super::source::{Clock, FrameSource, SourceError};
use crate::params::Params;
use serde::Serialize;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Capacity of the event channel.
pub const EVENT_CHANNEL_CAPACITY: usize = 4;

/// Why [`Mailbox::take_latest`] returned no frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TakeError {
    /// No frame within the timeout.
    Timeout,
    /// The producer closed the mailbox and no frame is left.
    Closed,
}

#[derive(Debug)]
struct Slot {
    /// The newest frame and when it was posted (its arrival).
    latest: Option<(Frame, Instant)>,
    spare: Vec<Frame>,
    closed: bool,
    posted: u64,
    overwritten: u64,
}

/// Single-slot mailbox of frames with a fixed buffer pool.
#[derive(Debug)]
pub struct Mailbox {
    slot: Mutex<Slot>,
    cv: Condvar,
    width_px: u32,
    height_px: u32,
}

impl Mailbox {
    /// A mailbox with a pool of `pool` frames of the given size.
    pub fn new(width_px: u32, height_px: u32, pool: usize) -> Self {
        Self {
            slot: Mutex::new(Slot {
                latest: None,
                spare: (0..pool).map(|_| Frame::new(width_px, height_px)).collect(),
                closed: false,
                posted: 0,
                overwritten: 0,
            }),
            cv: Condvar::new(),
            width_px,
            height_px,
        }
    }

    fn lock(&self) -> MutexGuard<'_, Slot> {
        // A panicking holder leaves consistent data (plain moves): keep going.
        self.slot.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A free buffer from the pool (a new one only if the pool is empty).
    pub fn take_spare(&self) -> Frame {
        let mut s = self.lock();
        s.spare
            .pop()
            .unwrap_or_else(|| Frame::new(self.width_px, self.height_px))
    }

    /// Returns a buffer to the pool.
    pub fn recycle(&self, frame: Frame) {
        self.lock().spare.push(frame);
    }

    /// Posts a frame, arrived now; an unprocessed older frame goes back to the pool (counted).
    pub fn post(&self, frame: Frame) {
        let arrived = Instant::now();
        let mut s = self.lock();
        if let Some((old, _)) = s.latest.replace((frame, arrived)) {
            s.spare.push(old);
            s.overwritten += 1;
        }
        s.posted += 1;
        drop(s);
        self.cv.notify_one();
    }

    /// Marks the end of the stream; wakes the consumer.
    pub fn close(&self) {
        self.lock().closed = true;
        self.cv.notify_all();
    }

    /// The newest frame and its arrival (when it was posted), waiting at most `timeout`.
    pub fn take_latest(&self, timeout: Duration) -> Result<(Frame, Instant), TakeError> {
        let s = self.lock();
        let (mut s, _) = self
            .cv
            .wait_timeout_while(s, timeout, |s| s.latest.is_none() && !s.closed)
            .unwrap_or_else(|p| p.into_inner());
        match s.latest.take() {
            Some(f) => Ok(f),
            None if s.closed => Err(TakeError::Closed),
            None => Err(TakeError::Timeout),
        }
    }

    /// Frames posted and frames overwritten before being processed.
    pub fn counts(&self) -> (u64, u64) {
        let s = self.lock();
        (s.posted, s.overwritten)
    }
}

/// When a processed frame arrived and when its detection finished (the shell's monotonic clock:
/// the frame-to-setpoint latency starts at `arrived`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameTiming {
    /// The source's frame counter.
    pub frame_id: u64,
    /// The frame reached the mailbox (the source returned it).
    pub arrived: Instant,
    /// The pipeline finished with it.
    pub detected: Instant,
    /// The search that gave its tags.
    pub search: SearchKind,
    /// The fallback decimation was used.
    pub fallback: bool,
}

/// Called by the detection thread after each measured frame's event is sent (e.g. to wake the
/// control loop so that a measurement is used at once, not at the next periodic tick).
pub type Waker = Arc<dyn Fn() + Send + Sync>;

/// What the worker reports.
#[derive(Debug, Clone, PartialEq)]
pub enum VisionEvent {
    /// A processed frame (with or without a measurement) and its timing.
    Output(Box<VisionOutput>, FrameTiming),
    /// The source failed or ended (the capture thread stops unless it is a stall or the
    /// source recovers by itself: [`FrameSource::recovers`]).
    Source(SourceError),
    /// A line from the source for the log (e.g. it was opened again).
    SourceNotice(String),
    /// No frame reached the detector for `camera.stall_timeout_s` (whatever the source does).
    Stalled {
        /// Time of the report, s (autopilot time).
        t_s: f64,
    },
}

/// Worker counters, for the log.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct WorkerStats {
    /// Frames the source delivered.
    pub frames_captured: u64,
    /// Frames replaced in the mailbox before the detector took them.
    pub frames_overwritten: u64,
    /// Frames processed.
    pub frames_processed: u64,
    /// Events dropped because the channel was full.
    pub events_dropped: u64,
}

#[derive(Debug, Default)]
struct Counters {
    processed: AtomicU64,
    dropped: AtomicU64,
}

/// What the control thread tells the detection thread before each frame.
#[derive(Debug, Clone, Copy, Default)]
struct SearchContext {
    /// The view gate's prior.
    prior: Option<PlatformPrior>,
    /// How much of the frame the mission needs searched.
    demand: VisionDemand,
}

/// Handle on the capture and detection threads.
#[derive(Debug)]
pub struct VisionWorker {
    events: Receiver<VisionEvent>,
    poses: Arc<Mutex<PoseHistory>>,
    context: Arc<Mutex<SearchContext>>,
    mailbox: Arc<Mailbox>,
    stop: Arc<AtomicBool>,
    counters: Arc<Counters>,
    threads: Vec<JoinHandle<()>>,
}

fn send(tx: &SyncSender<VisionEvent>, ev: VisionEvent, c: &Counters) -> bool {
    match tx.try_send(ev) {
        Ok(()) => true,
        Err(TrySendError::Full(_)) => {
            c.dropped.fetch_add(1, Ordering::Relaxed);
            true
        }
        Err(TrySendError::Disconnected(_)) => false,
    }
}

impl VisionWorker {
    /// Starts the threads. The pipeline is built on the detection thread (libapriltag's
    /// handles are not `Send`); its construction error is returned here.
    pub fn spawn(
        params: &Params,
        source: Box<dyn FrameSource>,
        clock: Clock,
    ) -> Result<Self, VisionError> {
        Self::spawn_with_waker(params, source, clock, None)
    }

    /// As [`VisionWorker::spawn`], calling `waker` after the event of every frame that gave a
    /// measurement.
    pub fn spawn_with_waker(
        params: &Params,
        mut source: Box<dyn FrameSource>,
        clock: Clock,
        waker: Option<Waker>,
    ) -> Result<Self, VisionError> {
        let cam = &params.camera;
        let mailbox = Arc::new(Mailbox::new(cam.width_px, cam.height_px, 3));
        let stop = Arc::new(AtomicBool::new(false));
        let counters = Arc::new(Counters::default());
        let poses = Arc::new(Mutex::new(PoseHistory::new(
            params.vision.pose_history_len,
            params.vision.max_pose_gap_s,
        )));
        let context: Arc<Mutex<SearchContext>> = Arc::new(Mutex::new(SearchContext::default()));
        let (tx, rx) = sync_channel(EVENT_CHANNEL_CAPACITY);
        let stall = Duration::from_secs_f64(cam.stall_timeout_s);

        let (init_tx, init_rx) = sync_channel::<Result<(), VisionError>>(1);
        let det = {
            let (params, mailbox, stop, counters, poses, context, tx, clock) = (
                params.clone(),
                mailbox.clone(),
                stop.clone(),
                counters.clone(),
                poses.clone(),
                context.clone(),
                tx.clone(),
                clock.clone(),
            );
            std::thread::Builder::new()
                .name("vision-detect".into())
                .spawn(move || {
                    let mut pipeline = match VisionPipeline::new(&params) {
                        Ok(p) => {
                            let _ = init_tx.send(Ok(()));
                            p
                        }
                        Err(e) => {
                            let _ = init_tx.send(Err(e));
                            return;
                        }
                    };
                    let mut local = PoseHistory::new(
                        params.vision.pose_history_len,
                        params.vision.max_pose_gap_s,
                    );
                    while !stop.load(Ordering::Relaxed) {
                        match mailbox.take_latest(stall) {
                            Ok((frame, arrived)) => {
                                local.copy_from(&poses.lock().unwrap_or_else(|p| p.into_inner()));
                                let ctx = *context.lock().unwrap_or_else(|p| p.into_inner());
                                pipeline.set_prior(ctx.prior);
                                pipeline.set_demand(ctx.demand);
                                let out = pipeline.detect(clock(), &frame, &local);
                                let timing = FrameTiming {
                                    frame_id: frame.frame_id,
                                    arrived,
                                    detected: Instant::now(),
                                    search: out.status.counts.search_kind(),
                                    fallback: out.status.counts.fallback,
                                };
                                mailbox.recycle(frame);
                                counters.processed.fetch_add(1, Ordering::Relaxed);
                                let measured = out.measurement.is_some();
                                let ev = VisionEvent::Output(Box::new(out), timing);
                                if !send(&tx, ev, &counters) {
                                    break;
                                }
                                if let (true, Some(w)) = (measured, waker.as_ref()) {
                                    w();
                                }
                            }
                            Err(TakeError::Timeout) => {
                                if !send(&tx, VisionEvent::Stalled { t_s: clock() }, &counters) {
                                    break;
                                }
                            }
                            Err(TakeError::Closed) => break,
                        }
                    }
                })
                .map_err(|e| VisionError::Detector {
                    reason: format!("cannot spawn the detection thread: {e}"),
                })?
        };
        match init_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(e),
            Err(_) => {
                return Err(VisionError::Detector {
                    reason: "detection thread ended during start-up".into(),
                })
            }
        }
        let cap = {
            let (mailbox, stop, counters) = (mailbox.clone(), stop.clone(), counters.clone());
            std::thread::Builder::new()
                .name("vision-capture".into())
                .spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        let mut f = mailbox.take_spare();
                        let r = source.next_frame(&mut f);
                        if let Some(notice) = source.take_notice() {
                            if !send(&tx, VisionEvent::SourceNotice(notice), &counters) {
                                break;
                            }
                        }
                        match r {
                            Ok(()) => mailbox.post(f),
                            Err(e) => {
                                mailbox.recycle(f);
                                let go_on = source.recovers()
                                    || matches!(e, SourceError::Stalled { .. })
                                    || (matches!(e, SourceError::BadFrame { .. })
                                        && source.url().starts_with("dir:"));
                                if !send(&tx, VisionEvent::Source(e), &counters) || !go_on {
                                    break;
                                }
                            }
                        }
                    }
                    mailbox.close();
                })
                .map_err(|e| VisionError::Detector {
                    reason: format!("cannot spawn the capture thread: {e}"),
                })?
        };
        Ok(Self {
            events: rx,
            poses,
            context,
            mailbox,
            stop,
            counters,
            threads: vec![det, cap],
        })
    }

    /// Records a vehicle pose (control side; cheap: one short lock).
    pub fn push_pose(&self, pose: VehiclePose) {
        self.poses
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push(pose);
    }

    /// Sets the platform estimate for the view gate of the next frames (control side, once a
    /// tick; `None`: every frame is searched).
    pub fn push_prior(&self, prior: Option<PlatformPrior>) {
        self.context.lock().unwrap_or_else(|p| p.into_inner()).prior = prior;
    }

    /// How much of the next frames the mission needs searched (the node's
    /// `vision_demand`, pushed by the control loop each tick).
    pub fn push_demand(&self, demand: VisionDemand) {
        self.context
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .demand = demand;
    }

    /// The next event, if one is ready.
    pub fn try_recv(&self) -> Option<VisionEvent> {
        self.events.try_recv().ok()
    }

    /// The next event, waiting at most `timeout`; `None` on timeout or when both threads ended.
    pub fn recv_timeout(&self, timeout: Duration) -> Option<VisionEvent> {
        self.events.recv_timeout(timeout).ok()
    }

    /// Counters so far.
    pub fn stats(&self) -> WorkerStats {
        let (posted, overwritten) = self.mailbox.counts();
        WorkerStats {
            frames_captured: posted,
            frames_overwritten: overwritten,
            frames_processed: self.counters.processed.load(Ordering::Relaxed),
            events_dropped: self.counters.dropped.load(Ordering::Relaxed),
        }
    }

    /// Asks both threads to stop and joins the detection thread; the capture thread ends at its
    /// next frame or read timeout (it is detached if it is still blocked in the source).
    pub fn stop(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        self.mailbox.close();
        // Unblock a detection thread waiting to send.
        while self.events.try_recv().is_ok() {}
        let cap = self.threads.pop();
        if let Some(det) = self.threads.pop() {
            let _ = det.join();
        }
        if let Some(cap) = cap {
            if cap.is_finished() {
                let _ = cap.join();
            }
        }
    }
}
