//! Camera frame sources behind one interface, chosen by the URL-like `camera.source`:
//!
//! | URL | source |
//! | --- | --- |
//! | `sitl:HOST:PORT` | the simulator's frame stream over loopback TCP (framing below) |
//! | `v4l2:/dev/videoN` | OpenCV `VideoCapture`, V4L2 backend |
//! | `gst:PIPELINE` | OpenCV `VideoCapture`, GStreamer backend (pipeline ending in `appsink`) |
//! | `file:VIDEO` | OpenCV `VideoCapture` on a video file |
//! | `dir:FOLDER` | the PGM/PNG/PNM images of a folder in name order (OpenCV imgcodecs) |
//!
//! Every frame carries its exposure time (autopilot time base): from the stream header
//! (`sitl:`), the video's position (`file:`), the frame index times `camera.frame_period_s`
//! (`dir:`, and `file:` without positions), the V4L2 driver's buffer timestamp mapped to the
//! given clock (`v4l2:`, [`super::buffer_time`]; a frame without a plausible one falls back to
//! the next), or the arrival time on the given clock minus `camera.capture_latency_s` (`gst:`). A source that stalls (no frame within
//! `camera.stall_timeout_s`, by socket read timeouts) or ends returns an error; none blocks
//! forever on a socket.
//!
//! # `sitl:` framing
//! Each frame is a 32-byte little-endian header then the pixels, row-major:
//!
//! | bytes | field |
//! | --- | --- |
//! | 0..4 | magic `b"DLF1"` |
//! | 4..12 | frame_id, u64 |
//! | 12..20 | exposure_time_us, u64 (autopilot time base, µs) |
//! | 20..22 | width, u16 |
//! | 22..24 | height, u16 |
//! | 24 | pixel format, u8 (0 = GRAY8) |
//! | 25..28 | reserved (0) |
//! | 28..32 | payload_len, u32 (= width x height for GRAY8) |

use super::frame::Frame;
use crate::params::CameraParams;
use opencv::core::{Mat, MatTraitConst};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc, videoio};
use std::io::{ErrorKind, Read};
use std::net::{TcpStream, ToSocketAddrs};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// Magic of the `sitl:` frame header.
pub const FRAME_MAGIC: [u8; 4] = *b"DLF1";
/// Length of the `sitl:` frame header, bytes.
pub const FRAME_HEADER_LEN: usize = 32;
/// Pixel format code of 8-bit grayscale.
pub const PIXEL_FORMAT_GRAY8: u8 = 0;
/// Largest accepted payload, bytes (guards against a corrupted length).
pub const MAX_PAYLOAD_BYTES: usize = 64 << 20;

/// A clock giving the current autopilot time, s (for live sources).
pub type Clock = Arc<dyn Fn() -> f64 + Send + Sync>;

/// Errors and end-of-stream events of a frame source.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SourceError {
    /// `camera.source` is not one of the known schemes.
    #[error("camera source `{url}`: unknown scheme (expected sitl:, v4l2:, gst:, file:, dir:)")]
    UnknownScheme {
        /// The URL.
        url: String,
    },
    /// The source could not be opened.
    #[error("camera source `{url}`: cannot open: {reason}")]
    Open {
        /// The URL.
        url: String,
        /// Why.
        reason: String,
    },
    /// No frame within the stall timeout.
    #[error("camera source `{url}`: stalled, no frame for {timeout_s} s")]
    Stalled {
        /// The URL.
        url: String,
        /// The timeout, s.
        timeout_s: f64,
    },
    /// The source ended (stream closed, end of file, last image).
    #[error("camera source `{url}`: ended after {frames} frames")]
    Ended {
        /// The URL.
        url: String,
        /// Frames delivered.
        frames: u64,
    },
    /// The stream ended inside a frame.
    #[error("camera source `{url}`: truncated frame: got {got_bytes} of {expected_bytes} bytes")]
    Truncated {
        /// The URL.
        url: String,
        /// Bytes read of the header or payload.
        got_bytes: usize,
        /// Bytes expected.
        expected_bytes: usize,
    },
    /// A header or image is malformed.
    #[error("camera source `{url}`: bad frame: {reason}")]
    BadFrame {
        /// The URL.
        url: String,
        /// What is wrong.
        reason: String,
    },
    /// An I/O error.
    #[error("camera source `{url}`: {reason}")]
    Io {
        /// The URL.
        url: String,
        /// The error.
        reason: String,
    },
    /// A live source is not there (yet, or again): opened again after `retry_in_s`.
    #[error(
        "camera source `{url}`: not available ({reason}); trying again in {retry_in_s:.1} s \
         (attempt {attempt}); until it is, the app follows the ground vehicle on GPS and does \
         not land"
    )]
    Unavailable {
        /// The URL.
        url: String,
        /// Why the last attempt failed.
        reason: String,
        /// Attempts so far.
        attempt: u64,
        /// Wait before the next attempt, s.
        retry_in_s: f64,
    },
}

/// A source of camera frames.
pub trait FrameSource: Send {
    /// Fills `frame` with the next frame (reusing its buffer when the size is unchanged).
    fn next_frame(&mut self, frame: &mut Frame) -> Result<(), SourceError>;
    /// The source's URL.
    fn url(&self) -> &str;
    /// Whether the source recovers from its errors by itself (a [`ReopeningSource`]): the
    /// capture thread then keeps reading after any error.
    fn recovers(&self) -> bool {
        false
    }
    /// A line for the log since the last call (e.g. the source was opened again), if any.
    fn take_notice(&mut self) -> Option<String> {
        None
    }
}

/// Opens the source named by `camera.source` the way [`open`] does, except that a live source
/// (`sitl:`, `v4l2:`, `gst:`) is a [`ReopeningSource`]: opened at its first read, waited for
/// while it is not there, and opened again when it drops. `file:` and `dir:` are opened at
/// once (their end is the end). An unknown scheme is an error at once.
pub fn open_live(camera: &CameraParams, clock: Clock) -> Result<Box<dyn FrameSource>, SourceError> {
    let url = camera.source.as_str();
    let live = ["sitl:", "v4l2:", "gst:"]
        .iter()
        .any(|scheme| url.starts_with(scheme));
    if !live {
        return open(camera, clock);
    }
    let cam = camera.clone();
    Ok(Box::new(ReopeningSource::new(
        url,
        camera.reopen_backoff_min_s,
        camera.reopen_backoff_max_s,
        Box::new(move || open(&cam, clock.clone())),
    )))
}

/// Opens a source (for [`ReopeningSource`]).
pub type Opener = Box<dyn FnMut() -> Result<Box<dyn FrameSource>, SourceError> + Send>;

/// A live source that is opened at its first read and opened again, with a doubling backoff
/// (`camera.reopen_backoff_min_s` up to `camera.reopen_backoff_max_s`, back to the minimum
/// once open), whenever it fails or ends; a stall (no frame within the timeout, the stream
/// still open) is reported and the stream kept. Every failed attempt is one
/// [`SourceError::Unavailable`]; a successful open after a failure or a drop is a notice
/// ([`FrameSource::take_notice`]). Between attempts it sleeps at most the backoff (the
/// worker's capture thread may be detached while it sleeps, as when blocked in a read).
pub struct ReopeningSource {
    url: String,
    open: Opener,
    inner: Option<Box<dyn FrameSource>>,
    min_s: f64,
    max_s: f64,
    wait_s: f64,
    /// Failed attempts since the source was last open.
    failed: u64,
    /// Whether an attempt was made since the source was last open (the first read's is not
    /// waited for).
    dropped: bool,
    opens: u64,
    notice: Option<String>,
    sleep: Sleeper,
}

/// Sleeps for the given seconds (for [`ReopeningSource`]; tests record instead).
pub type Sleeper = Box<dyn FnMut(f64) + Send>;

impl std::fmt::Debug for ReopeningSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ReopeningSource")
            .field("url", &self.url)
            .field("open", &self.inner.is_some())
            .field("failed", &self.failed)
            .field("opens", &self.opens)
            .finish()
    }
}

impl ReopeningSource {
    /// A source for `url` opened by `open`, backoff from `min_s` doubling up to `max_s`.
    pub fn new(url: &str, min_s: f64, max_s: f64, open: Opener) -> Self {
        Self {
            url: url.to_string(),
            open,
            inner: None,
            min_s,
            max_s: max_s.max(min_s),
            wait_s: min_s,
            failed: 0,
            dropped: false,
            opens: 0,
            notice: None,
            sleep: Box::new(|s| std::thread::sleep(Duration::from_secs_f64(s))),
        }
    }

    /// The same with another way to wait between attempts (tests).
    pub fn with_sleeper(mut self, sleep: Sleeper) -> Self {
        self.sleep = sleep;
        self
    }

    /// Times the source was opened.
    pub fn opens(&self) -> u64 {
        self.opens
    }

    fn attempt(&mut self) -> Result<(), SourceError> {
        if self.failed > 0 || self.dropped {
            (self.sleep)(self.wait_s);
        }
        match (self.open)() {
            Ok(s) => {
                if self.failed > 0 || self.opens > 0 {
                    self.notice = Some(format!(
                        "camera source `{}`: open{} after {} failed attempt(s)",
                        self.url,
                        if self.opens > 0 { " again" } else { "" },
                        self.failed
                    ));
                }
                self.inner = Some(s);
                self.opens += 1;
                self.failed = 0;
                self.dropped = false;
                self.wait_s = self.min_s;
                Ok(())
            }
            Err(e) => {
                self.failed += 1;
                self.dropped = true;
                // The wait doubles from the second failed attempt on (the first one is
                // retried after the minimum).
                if self.failed > 1 {
                    self.wait_s = (self.wait_s * 2.0).min(self.max_s);
                }
                let reason = match e {
                    SourceError::Open { reason, .. } => reason,
                    other => other.to_string(),
                };
                Err(SourceError::Unavailable {
                    url: self.url.clone(),
                    reason,
                    attempt: self.failed,
                    retry_in_s: self.wait_s,
                })
            }
        }
    }
}

impl FrameSource for ReopeningSource {
    fn next_frame(&mut self, frame: &mut Frame) -> Result<(), SourceError> {
        if self.inner.is_none() {
            self.attempt()?;
        }
        let Some(inner) = self.inner.as_mut() else {
            return Err(SourceError::Open {
                url: self.url.clone(),
                reason: "not open".into(),
            });
        };
        match inner.next_frame(frame) {
            Ok(()) => Ok(()),
            Err(e @ SourceError::Stalled { .. }) => Err(e),
            Err(e) => {
                self.inner = None;
                self.dropped = true;
                Err(e)
            }
        }
    }

    fn url(&self) -> &str {
        &self.url
    }

    fn recovers(&self) -> bool {
        true
    }

    fn take_notice(&mut self) -> Option<String> {
        self.notice
            .take()
            .or_else(|| self.inner.as_mut().and_then(|i| i.take_notice()))
    }
}

/// Opens the source named by `camera.source`; `clock` dates the frames of live sources.
pub fn open(camera: &CameraParams, clock: Clock) -> Result<Box<dyn FrameSource>, SourceError> {
    let url = camera.source.as_str();
    if let Some(addr) = url.strip_prefix("sitl:") {
        Ok(Box::new(SitlSource::connect(addr, camera)?))
    } else if let Some(dir) = url.strip_prefix("dir:") {
        Ok(Box::new(DirSource::open(dir, camera)?))
    } else if url.starts_with("v4l2:") || url.starts_with("gst:") || url.starts_with("file:") {
        Ok(Box::new(CaptureSource::open(camera, clock)?))
    } else {
        Err(SourceError::UnknownScheme { url: url.into() })
    }
}

/// Encodes a `sitl:` frame header (for the simulator side and tests).
pub fn encode_header(
    frame_id: u64,
    exposure_time_us: u64,
    width_px: u16,
    height_px: u16,
    payload_len: u32,
) -> [u8; FRAME_HEADER_LEN] {
    let mut h = [0u8; FRAME_HEADER_LEN];
    h[0..4].copy_from_slice(&FRAME_MAGIC);
    h[4..12].copy_from_slice(&frame_id.to_le_bytes());
    h[12..20].copy_from_slice(&exposure_time_us.to_le_bytes());
    h[20..22].copy_from_slice(&width_px.to_le_bytes());
    h[22..24].copy_from_slice(&height_px.to_le_bytes());
    h[24] = PIXEL_FORMAT_GRAY8;
    h[28..32].copy_from_slice(&payload_len.to_le_bytes());
    h
}

/// The decoded fields of a `sitl:` header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameHeader {
    /// Frame counter.
    pub frame_id: u64,
    /// Exposure time, µs of autopilot time.
    pub exposure_time_us: u64,
    /// Width, px.
    pub width_px: u16,
    /// Height, px.
    pub height_px: u16,
    /// Pixel format code.
    pub pixel_format: u8,
    /// Payload length, bytes.
    pub payload_len: u32,
}

/// Decodes and checks a `sitl:` header (magic, GRAY8, payload = width x height, size cap).
pub fn decode_header(h: &[u8; FRAME_HEADER_LEN]) -> Result<FrameHeader, String> {
    let u64_at = |i: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&h[i..i + 8]);
        u64::from_le_bytes(b)
    };
    if h[0..4] != FRAME_MAGIC {
        return Err(format!("magic {:?}, expected \"DLF1\"", &h[0..4]));
    }
    let hd = FrameHeader {
        frame_id: u64_at(4),
        exposure_time_us: u64_at(12),
        width_px: u16::from_le_bytes([h[20], h[21]]),
        height_px: u16::from_le_bytes([h[22], h[23]]),
        pixel_format: h[24],
        payload_len: u32::from_le_bytes([h[28], h[29], h[30], h[31]]),
    };
    if hd.pixel_format != PIXEL_FORMAT_GRAY8 {
        return Err(format!(
            "pixel format {}, expected 0 (GRAY8)",
            hd.pixel_format
        ));
    }
    let n = usize::from(hd.width_px) * usize::from(hd.height_px);
    if hd.payload_len as usize != n {
        return Err(format!(
            "payload_len {} != width x height = {}x{} = {n}",
            hd.payload_len, hd.width_px, hd.height_px
        ));
    }
    if n == 0 || n > MAX_PAYLOAD_BYTES {
        return Err(format!(
            "{}x{} frame outside (0, {MAX_PAYLOAD_BYTES}] bytes",
            hd.width_px, hd.height_px
        ));
    }
    Ok(hd)
}

/// The simulator's frame stream (`sitl:HOST:PORT`).
#[derive(Debug)]
pub struct SitlSource {
    url: String,
    stream: TcpStream,
    timeout_s: f64,
    frames: u64,
}

impl SitlSource {
    /// Connects (within the stall timeout) and sets the read timeout to it.
    pub fn connect(addr: &str, camera: &CameraParams) -> Result<Self, SourceError> {
        let url = format!("sitl:{addr}");
        let open_err = |reason: String| SourceError::Open {
            url: url.clone(),
            reason,
        };
        let timeout = Duration::from_secs_f64(camera.stall_timeout_s);
        let sock = addr
            .to_socket_addrs()
            .map_err(|e| open_err(e.to_string()))?
            .next()
            .ok_or_else(|| open_err("address resolves to nothing".into()))?;
        let stream =
            TcpStream::connect_timeout(&sock, timeout).map_err(|e| open_err(e.to_string()))?;
        stream
            .set_read_timeout(Some(timeout))
            .map_err(|e| open_err(e.to_string()))?;
        let _ = stream.set_nodelay(true);
        Ok(Self {
            url,
            stream,
            timeout_s: camera.stall_timeout_s,
            frames: 0,
        })
    }

    /// Reads exactly `buf.len()` bytes; `Ok(false)` on a clean end before the first byte.
    fn read_full(&mut self, buf: &mut [u8], allow_eof: bool) -> Result<bool, SourceError> {
        let mut got = 0;
        while got < buf.len() {
            match self.stream.read(&mut buf[got..]) {
                Ok(0) if got == 0 && allow_eof => return Ok(false),
                Ok(0) => {
                    return Err(SourceError::Truncated {
                        url: self.url.clone(),
                        got_bytes: got,
                        expected_bytes: buf.len(),
                    })
                }
                Ok(n) => got += n,
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    return Err(SourceError::Stalled {
                        url: self.url.clone(),
                        timeout_s: self.timeout_s,
                    })
                }
                Err(e) => {
                    return Err(SourceError::Io {
                        url: self.url.clone(),
                        reason: e.to_string(),
                    })
                }
            }
        }
        Ok(true)
    }
}

impl FrameSource for SitlSource {
    fn next_frame(&mut self, frame: &mut Frame) -> Result<(), SourceError> {
        let mut h = [0u8; FRAME_HEADER_LEN];
        if !self.read_full(&mut h, true)? {
            return Err(SourceError::Ended {
                url: self.url.clone(),
                frames: self.frames,
            });
        }
        let hd = decode_header(&h).map_err(|reason| SourceError::BadFrame {
            url: self.url.clone(),
            reason,
        })?;
        let n = hd.payload_len as usize;
        frame.pixels.resize(n, 0);
        let mut px = std::mem::take(&mut frame.pixels);
        let r = self.read_full(&mut px, false);
        frame.pixels = px;
        r?;
        frame.frame_id = hd.frame_id;
        frame.t_exposure_s = hd.exposure_time_us as f64 * 1e-6;
        frame.width_px = u32::from(hd.width_px);
        frame.height_px = u32::from(hd.height_px);
        self.frames += 1;
        Ok(())
    }

    fn url(&self) -> &str {
        &self.url
    }
}

fn mat_to_frame(url: &str, m: &Mat, gray: &mut Mat, frame: &mut Frame) -> Result<(), SourceError> {
    let bad = |reason: String| SourceError::BadFrame {
        url: url.into(),
        reason,
    };
    let src = match m.channels() {
        1 => m,
        3 | 4 => {
            let code = if m.channels() == 3 {
                imgproc::COLOR_BGR2GRAY
            } else {
                imgproc::COLOR_BGRA2GRAY
            };
            imgproc::cvt_color_def(m, gray, code).map_err(|e| bad(e.message))?;
            &*gray
        }
        c => return Err(bad(format!("{c} channels"))),
    };
    if src.depth() != opencv::core::CV_8U {
        return Err(bad(format!("pixel depth {} is not 8-bit", src.depth())));
    }
    let (w, h) = (src.cols().max(0) as usize, src.rows().max(0) as usize);
    frame.pixels.resize(w * h, 0);
    for r in 0..h {
        let row = src.at_row::<u8>(r as i32).map_err(|e| bad(e.message))?;
        frame.pixels[r * w..(r + 1) * w].copy_from_slice(&row[..w]);
    }
    frame.width_px = w as u32;
    frame.height_px = h as u32;
    Ok(())
}

/// The images of a folder, in name order (`dir:FOLDER`).
#[derive(Debug)]
pub struct DirSource {
    url: String,
    files: Vec<PathBuf>,
    next: usize,
    period_s: f64,
    mat: Mat,
    gray: Mat,
}

impl DirSource {
    /// Lists the `.pgm`, `.pnm` and `.png` files of `dir`.
    pub fn open(dir: &str, camera: &CameraParams) -> Result<Self, SourceError> {
        let url = format!("dir:{dir}");
        let rd = std::fs::read_dir(dir).map_err(|e| SourceError::Open {
            url: url.clone(),
            reason: e.to_string(),
        })?;
        let mut files: Vec<PathBuf> = rd
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| {
                p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    matches!(e.to_ascii_lowercase().as_str(), "pgm" | "pnm" | "png")
                })
            })
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(SourceError::Open {
                url,
                reason: "no .pgm/.pnm/.png image".into(),
            });
        }
        Ok(Self {
            url,
            files,
            next: 0,
            period_s: camera.frame_period_s,
            mat: Mat::default(),
            gray: Mat::default(),
        })
    }
}

impl FrameSource for DirSource {
    fn next_frame(&mut self, frame: &mut Frame) -> Result<(), SourceError> {
        let Some(path) = self.files.get(self.next) else {
            return Err(SourceError::Ended {
                url: self.url.clone(),
                frames: self.next as u64,
            });
        };
        let p = path.to_string_lossy().into_owned();
        self.mat = imgcodecs::imread(&p, imgcodecs::IMREAD_GRAYSCALE).map_err(|e| {
            SourceError::BadFrame {
                url: self.url.clone(),
                reason: format!("{p}: {}", e.message),
            }
        })?;
        if self.mat.empty() {
            return Err(SourceError::BadFrame {
                url: self.url.clone(),
                reason: format!("{p}: not a readable image"),
            });
        }
        mat_to_frame(&self.url, &self.mat, &mut self.gray, frame)?;
        frame.frame_id = self.next as u64;
        frame.t_exposure_s = self.next as f64 * self.period_s;
        self.next += 1;
        Ok(())
    }

    fn url(&self) -> &str {
        &self.url
    }
}

/// OpenCV `VideoCapture` (`v4l2:`, `gst:`, `file:`).
pub struct CaptureSource {
    url: String,
    cap: videoio::VideoCapture,
    live: bool,
    clock: Clock,
    latency_s: f64,
    period_s: f64,
    frames: u64,
    mat: Mat,
    gray: Mat,
    /// `v4l2:`: the buffer timestamps' mapping (None: other backends).
    buffer_clock: Option<super::buffer_time::BufferClock>,
    notice: Option<String>,
}

/// CLOCK_MONOTONIC now, s (the clock of V4L2 buffer timestamps); None where unreadable.
fn monotonic_now_s() -> Option<f64> {
    #[cfg(target_os = "linux")]
    {
        nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC)
            .ok()
            .map(|t| t.tv_sec() as f64 + t.tv_nsec() as f64 * 1e-9)
    }
    #[cfg(not(target_os = "linux"))]
    {
        None
    }
}

impl std::fmt::Debug for CaptureSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CaptureSource")
            .field("url", &self.url)
            .field("frames", &self.frames)
            .finish_non_exhaustive()
    }
}

impl CaptureSource {
    /// Opens the device, pipeline or file of `camera.source`.
    pub fn open(camera: &CameraParams, clock: Clock) -> Result<Self, SourceError> {
        let url = camera.source.clone();
        let (target, api, live) = if let Some(d) = url.strip_prefix("v4l2:") {
            (d, videoio::CAP_V4L2, true)
        } else if let Some(p) = url.strip_prefix("gst:") {
            (p, videoio::CAP_GSTREAMER, true)
        } else if let Some(f) = url.strip_prefix("file:") {
            (f, videoio::CAP_ANY, false)
        } else {
            return Err(SourceError::UnknownScheme { url });
        };
        let open_err = |reason: String| SourceError::Open {
            url: url.clone(),
            reason,
        };
        let mut cap =
            videoio::VideoCapture::from_file(target, api).map_err(|e| open_err(e.message))?;
        if !cap.is_opened().map_err(|e| open_err(e.message))? {
            return Err(open_err("VideoCapture did not open".into()));
        }
        let ms = camera.stall_timeout_s * 1e3;
        // Honoured by the backends that support it; the worker's stall watchdog covers the rest.
        let _ = cap.set(videoio::CAP_PROP_READ_TIMEOUT_MSEC, ms);
        if live {
            let _ = cap.set(videoio::CAP_PROP_FRAME_WIDTH, f64::from(camera.width_px));
            let _ = cap.set(videoio::CAP_PROP_FRAME_HEIGHT, f64::from(camera.height_px));
        }
        Ok(Self {
            url,
            cap,
            live,
            clock,
            latency_s: camera.capture_latency_s,
            period_s: camera.frame_period_s,
            frames: 0,
            mat: Mat::default(),
            gray: Mat::default(),
            buffer_clock: (api == videoio::CAP_V4L2).then(super::buffer_time::BufferClock::new),
            notice: None,
        })
    }
}

impl FrameSource for CaptureSource {
    fn next_frame(&mut self, frame: &mut Frame) -> Result<(), SourceError> {
        let ok = self.cap.read(&mut self.mat).map_err(|e| SourceError::Io {
            url: self.url.clone(),
            reason: e.message,
        })?;
        if !ok || self.mat.empty() {
            return Err(SourceError::Ended {
                url: self.url.clone(),
                frames: self.frames,
            });
        }
        let t_arrival = (self.clock)();
        let mono = monotonic_now_s();
        mat_to_frame(&self.url, &self.mat, &mut self.gray, frame)?;
        frame.frame_id = self.frames;
        frame.t_exposure_s = if let Some(bc) = self.buffer_clock.as_mut() {
            let buffer_ms = self.cap.get(videoio::CAP_PROP_POS_MSEC).ok();
            let (t, _, notice) = match mono {
                Some(m) => bc.exposure(buffer_ms, m, t_arrival, self.latency_s),
                None => bc.exposure(None, 0.0, t_arrival, self.latency_s),
            };
            if notice.is_some() {
                self.notice = notice;
            }
            t
        } else if self.live {
            t_arrival - self.latency_s
        } else {
            match self.cap.get(videoio::CAP_PROP_POS_MSEC) {
                Ok(ms) if ms > 0.0 || self.frames == 0 => ms * 1e-3,
                _ => self.frames as f64 * self.period_s,
            }
        };
        self.frames += 1;
        Ok(())
    }

    fn url(&self) -> &str {
        &self.url
    }

    fn take_notice(&mut self) -> Option<String> {
        self.notice.take()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_roundtrip_and_checks() {
        let h = encode_header(7, 1_234_567, 640, 480, 640 * 480);
        let d = decode_header(&h).unwrap();
        assert_eq!((d.frame_id, d.exposure_time_us), (7, 1_234_567));
        assert_eq!(
            (d.width_px, d.height_px, d.payload_len),
            (640, 480, 307_200)
        );
        let mut bad = h;
        bad[0] = b'X';
        assert!(decode_header(&bad).unwrap_err().contains("magic"));
        let short = encode_header(7, 0, 640, 480, 100);
        assert!(decode_header(&short).unwrap_err().contains("payload_len"));
        let mut fmt = h;
        fmt[24] = 3;
        assert!(decode_header(&fmt).unwrap_err().contains("GRAY8"));
    }

    /// A fake live source: `frames` frames, then it ends.
    struct Fake {
        left: u32,
    }

    impl FrameSource for Fake {
        fn next_frame(&mut self, frame: &mut Frame) -> Result<(), SourceError> {
            if self.left == 0 {
                return Err(SourceError::Ended {
                    url: "fake".into(),
                    frames: 2,
                });
            }
            self.left -= 1;
            frame.frame_id += 1;
            Ok(())
        }

        fn url(&self) -> &str {
            "fake"
        }
    }

    #[test]
    fn given_a_source_not_there_yet_then_dropping_then_it_is_waited_for_and_reopened_with_backoff()
    {
        // Given an opener refused 4 times, then a source of 2 frames, then a good one again
        let mut calls = 0u32;
        let opener: Opener = Box::new(move || {
            calls += 1;
            if calls <= 4 {
                Err(SourceError::Open {
                    url: "fake".into(),
                    reason: "Connection refused".into(),
                })
            } else {
                Ok(Box::new(Fake { left: 2 }) as Box<dyn FrameSource>)
            }
        });
        // (the waits are recorded, not slept)
        let slept = Arc::new(std::sync::Mutex::new(Vec::new()));
        let rec = slept.clone();
        let mut src =
            ReopeningSource::new("sitl:fake", 0.5, 1.5, opener).with_sleeper(Box::new(move |s| {
                rec.lock().unwrap_or_else(|p| p.into_inner()).push(s)
            }));
        let mut frame = Frame::new(1, 1);
        // When read: four failed attempts, each an Unavailable naming the cause
        for attempt in 1..=4 {
            match src.next_frame(&mut frame) {
                Err(SourceError::Unavailable {
                    attempt: a, reason, ..
                }) => assert_eq!((a, reason.as_str()), (attempt, "Connection refused")),
                other => panic!("{other:?}"),
            }
        }
        assert!(src.recovers() && src.take_notice().is_none());
        // Then it opens, says so once, and delivers its frames
        assert_eq!(src.next_frame(&mut frame), Ok(()));
        let notice = src.take_notice().expect("notice");
        assert!(notice.contains("after 4 failed attempt"), "{notice}");
        assert_eq!(src.next_frame(&mut frame), Ok(()));
        // When it ends, the end is reported and the next read opens it again
        assert!(matches!(
            src.next_frame(&mut frame),
            Err(SourceError::Ended { .. })
        ));
        assert_eq!(src.next_frame(&mut frame), Ok(()));
        assert!(src.take_notice().expect("notice").contains("open again"));
        assert_eq!(src.opens(), 2);
        // The first attempt was at once; then 0.5 s, doubling up to the 1.5 s maximum; after
        // the drop, back to the minimum
        let slept = slept.lock().unwrap_or_else(|p| p.into_inner()).clone();
        assert_eq!(slept, vec![0.5, 1.0, 1.5, 1.5, 0.5]);
    }
}
