//! The flight log: an MCAP file of JSON messages, each channel with a JSON Schema derived from its
//! record type, so Foxglove Studio (and the `mcap` Python reader) open it as is.
//!
//! Message log times are the core's time base (autopilot seconds) in nanoseconds. Records live in
//! [`records`]; `dynland plot` reads them back with [`read_topic`].

pub mod records;

use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Errors of the flight log.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The file could not be created, read or written.
    #[error("flight log {path}: {source}")]
    Io {
        /// Log path.
        path: PathBuf,
        /// Cause.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP layer failed.
    #[error("flight log {path}: mcap: {message}")]
    Mcap {
        /// Log path.
        path: PathBuf,
        /// Cause.
        message: String,
    },
    /// A record could not be encoded or decoded.
    #[error("flight log {path}: topic {topic}: {message}")]
    Json {
        /// Log path.
        path: PathBuf,
        /// Topic.
        topic: String,
        /// Cause.
        message: String,
    },
}

/// Writes the flight log. Channels are registered on first use of a topic.
pub struct FlightLog {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    channels: HashMap<&'static str, u16>,
    sequence: u32,
    buf: Vec<u8>,
    written: u64,
}

impl FlightLog {
    /// Creates (truncates) the log file.
    pub fn create(path: &Path) -> Result<Self, LogError> {
        let file = File::create(path).map_err(|source| LogError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let writer = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library("dynland")
            .create(BufWriter::new(file))
            .map_err(|e| LogError::Mcap {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
        Ok(Self {
            path: path.to_path_buf(),
            writer: Some(writer),
            channels: HashMap::new(),
            sequence: 0,
            buf: Vec::with_capacity(4096),
            written: 0,
        })
    }

    /// Path of the log.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Messages written so far.
    pub fn written(&self) -> u64 {
        self.written
    }

    fn mcap_err(&self, e: impl std::fmt::Display) -> LogError {
        LogError::Mcap {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    /// Writes one [`records::Record`] on its topic at time `t_s`.
    pub fn write_record(&mut self, t_s: f64, record: &records::Record) -> Result<(), LogError> {
        use records::Record as R;
        let topic = record.topic();
        match record {
            R::Vehicle(r) => self.write(topic, t_s, r),
            R::Reference(r) => self.write(topic, t_s, r),
            R::Plan(r) => self.write(topic, t_s, r),
            R::Platform(r) => self.write(topic, t_s, r),
            R::Measurement(r) => self.write(topic, t_s, r),
            R::Fsm(r) => self.write(topic, t_s, r),
            R::Setpoint(r) => self.write(topic, t_s, r),
            R::Event(r) => self.write(topic, t_s, r),
            R::Latency(r) => self.write(topic, t_s, r),
        }
    }

    /// Writes one record on `topic` at time `t_s` (core time base, s).
    pub fn write<T: Serialize + JsonSchema>(
        &mut self,
        topic: &'static str,
        t_s: f64,
        record: &T,
    ) -> Result<(), LogError> {
        let channel = match self.channels.get(topic) {
            Some(c) => *c,
            None => {
                let schema = schemars::schema_for!(T);
                let schema_json = serde_json::to_vec(&schema).map_err(|e| LogError::Json {
                    path: self.path.clone(),
                    topic: topic.into(),
                    message: e.to_string(),
                })?;
                let name = std::any::type_name::<T>()
                    .rsplit("::")
                    .next()
                    .unwrap_or(topic);
                let w = self.writer.as_mut().ok_or_else(|| LogError::Mcap {
                    path: self.path.clone(),
                    message: "log already finished".into(),
                })?;
                let schema_id = w
                    .add_schema(name, "jsonschema", &schema_json)
                    .map_err(|e| LogError::Mcap {
                        path: self.path.clone(),
                        message: e.to_string(),
                    })?;
                let id = w
                    .add_channel(schema_id, topic, "json", &BTreeMap::new())
                    .map_err(|e| LogError::Mcap {
                        path: self.path.clone(),
                        message: e.to_string(),
                    })?;
                self.channels.insert(topic, id);
                id
            }
        };
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, record).map_err(|e| LogError::Json {
            path: self.path.clone(),
            topic: topic.into(),
            message: e.to_string(),
        })?;
        let t_ns = if t_s.is_finite() && t_s > 0.0 {
            (t_s * 1e9) as u64
        } else {
            0
        };
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: t_ns,
            publish_time: t_ns,
        };
        let res = match self.writer.as_mut() {
            Some(w) => w.write_to_known_channel(&header, &self.buf),
            None => return Err(self.mcap_err("log already finished")),
        };
        res.map_err(|e| self.mcap_err(e))?;
        self.written += 1;
        Ok(())
    }

    /// Flushes buffered data to the file (the file stays open).
    pub fn flush(&mut self) -> Result<(), LogError> {
        let res = match self.writer.as_mut() {
            Some(w) => w.flush(),
            None => return Ok(()),
        };
        res.map_err(|e| self.mcap_err(e))
    }

    /// Writes the summary and closes the file. Idempotent.
    pub fn finish(&mut self) -> Result<(), LogError> {
        if let Some(mut w) = self.writer.take() {
            w.finish().map_err(|e| self.mcap_err(e))?;
        }
        Ok(())
    }
}

impl Drop for FlightLog {
    fn drop(&mut self) {
        // Nothing is lost on an early return or a panic unwinding through the shell.
        let _ = self.finish();
    }
}

/// Reads every message of `topic` as `T`, with its log time in seconds.
pub fn read_topic<T: DeserializeOwned>(
    path: &Path,
    topic: &str,
) -> Result<Vec<(f64, T)>, LogError> {
    let bytes = std::fs::read(path).map_err(|source| LogError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let stream = mcap::MessageStream::new(&bytes).map_err(|e| LogError::Mcap {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let mut out = vec![];
    for m in stream {
        let m = m.map_err(|e| LogError::Mcap {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        if m.channel.topic != topic {
            continue;
        }
        let v: T = serde_json::from_slice(&m.data).map_err(|e| LogError::Json {
            path: path.to_path_buf(),
            topic: topic.into(),
            message: e.to_string(),
        })?;
        out.push((m.log_time as f64 * 1e-9, v));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::records::VehicleRecord;
    use super::*;

    #[test]
    fn given_records_when_written_and_read_back_then_identical() {
        let dir = std::env::temp_dir().join(format!("dynland-log-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.mcap");
        let mut log = FlightLog::create(&path).unwrap();
        let recs: Vec<VehicleRecord> = (0..5)
            .map(|i| VehicleRecord {
                p_ned_m: [i as f64, 2.0, -1.0],
                v_ned_mps: [0.5, 0.0, 0.0],
                q_ned_frd_wxyz: [1.0, 0.0, 0.0, 0.0],
            })
            .collect();
        for (i, r) in recs.iter().enumerate() {
            log.write("/vehicle/state", 1.0 + i as f64 * 0.1, r)
                .unwrap();
        }
        log.finish().unwrap();
        let back: Vec<(f64, VehicleRecord)> = read_topic(&path, "/vehicle/state").unwrap();
        assert_eq!(back.len(), 5);
        assert_eq!(back[3].1, recs[3]);
        assert!((back[3].0 - 1.3).abs() < 1e-6);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn given_missing_file_then_error_names_path() {
        let e = read_topic::<VehicleRecord>(Path::new("/nonexistent/x.mcap"), "/a").unwrap_err();
        assert!(e.to_string().contains("/nonexistent/x.mcap"));
    }
}
