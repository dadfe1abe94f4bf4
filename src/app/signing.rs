//! MAVLink 2 signing in the shell: the key file, the persisted timestamp and the wall clock
//! (the pure signing is [`crate::node::signing`]).

use crate::node::signing::{start_timestamp, unix_us_to_ticks, KeyFormatError, SigningKey};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// Signing could not be set up: which file, and why.
#[derive(Debug, thiserror::Error)]
pub enum SigningSetupError {
    /// The key file cannot be read.
    #[error("MAVLink signing key file `{file}` (app.signing_key_file): cannot read it: {source}")]
    KeyRead {
        /// The file.
        file: String,
        /// Why.
        source: std::io::Error,
    },
    /// The key file is not UTF-8 text.
    #[error("MAVLink signing key file `{file}` (app.signing_key_file): not text (expected one line: 64 hex digits or a passphrase)")]
    KeyNotText {
        /// The file.
        file: String,
    },
    /// The key file's text is not a key.
    #[error("MAVLink signing key file `{file}` (app.signing_key_file): {reason}")]
    KeyFormat {
        /// The file.
        file: String,
        /// Why.
        reason: KeyFormatError,
    },
    /// The timestamp file exists but cannot be read or does not hold a number.
    #[error("MAVLink signing timestamp file `{file}` (app.signing_timestamp_file): {reason}")]
    Timestamp {
        /// The file.
        file: String,
        /// Why.
        reason: String,
    },
}

/// The key, the timestamp file and the first timestamp of a flight.
#[derive(Debug, Clone)]
pub struct SigningSetup {
    /// The key.
    pub key: SigningKey,
    /// The key file as named in the params.
    pub key_file: String,
    /// Where the timestamp is persisted.
    pub timestamp_file: PathBuf,
    /// The first timestamp to use, ticks.
    pub start_ticks: u64,
}

/// The timestamp file of a key file: `app.signing_timestamp_file`, else the key's path with
/// `.timestamp` appended.
pub fn timestamp_path(key_file: &str, timestamp_file: &str) -> PathBuf {
    if timestamp_file.is_empty() {
        PathBuf::from(format!("{key_file}.timestamp"))
    } else {
        PathBuf::from(timestamp_file)
    }
}

/// Reads the key file and the persisted timestamp (a missing timestamp file is a first start);
/// the first timestamp is max(now, persisted + 1 s).
pub fn load(key_file: &str, timestamp_file: &str) -> Result<SigningSetup, SigningSetupError> {
    let bytes = std::fs::read(key_file).map_err(|source| SigningSetupError::KeyRead {
        file: key_file.to_string(),
        source,
    })?;
    let text = String::from_utf8(bytes).map_err(|_| SigningSetupError::KeyNotText {
        file: key_file.to_string(),
    })?;
    let key = SigningKey::parse(&text).map_err(|reason| SigningSetupError::KeyFormat {
        file: key_file.to_string(),
        reason,
    })?;
    let ts_path = timestamp_path(key_file, timestamp_file);
    let persisted = read_timestamp(&ts_path)?;
    Ok(SigningSetup {
        key,
        key_file: key_file.to_string(),
        start_ticks: start_timestamp(now_ticks(), persisted),
        timestamp_file: ts_path,
    })
}

/// The persisted timestamp (None: no file yet).
pub fn read_timestamp(path: &Path) -> Result<Option<u64>, SigningSetupError> {
    let err = |reason: String| SigningSetupError::Timestamp {
        file: path.display().to_string(),
        reason,
    };
    match std::fs::read_to_string(path) {
        Ok(text) => text
            .trim()
            .parse::<u64>()
            .map(Some)
            .map_err(|_| err(format!("`{}` is not a decimal number of 10 us ticks (delete the file only if no flight signed with this key in the last minute)", text.trim()))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(err(format!("cannot read it: {e}"))),
    }
}

/// Persists `ticks` (written to a temporary file, then renamed over the old one).
pub fn write_timestamp(path: &Path, ticks: u64) -> std::io::Result<()> {
    let tmp = PathBuf::from(format!("{}.tmp", path.display()));
    std::fs::write(&tmp, format!("{ticks}\n"))?;
    std::fs::rename(&tmp, path)
}

/// The wall clock as a signing timestamp, ticks.
pub fn now_ticks() -> u64 {
    let us = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros().min(u128::from(u64::MAX)) as u64);
    unix_us_to_ticks(us)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("dynland-signing-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn given_a_key_file_and_a_persisted_timestamp_when_loaded_then_it_starts_above_it() {
        // Given a passphrase key and a timestamp persisted far in the future (a clock set back).
        let d = dir("load");
        let key = d.join("k.key");
        std::fs::write(&key, "dynland\n").unwrap();
        let key = key.to_str().unwrap();
        let far = now_ticks() + 3_600 * 100_000;
        write_timestamp(&timestamp_path(key, ""), far).unwrap();
        // When loaded, then the start is above the persisted one; the key is SHA-256's.
        let s = load(key, "").unwrap();
        assert!(s.start_ticks > far, "{} <= {far}", s.start_ticks);
        assert_eq!(s.key, SigningKey::from_passphrase("dynland"));
        assert_eq!(s.timestamp_file, d.join("k.key.timestamp"));
        // Without a timestamp file: the clock.
        let other = d.join("t");
        let s = load(key, other.to_str().unwrap()).unwrap();
        assert!(s.start_ticks.abs_diff(now_ticks()) < 100_000);
    }

    #[test]
    fn given_missing_or_bad_files_then_errors_name_file_key_and_reason() {
        let d = dir("bad");
        let missing = d.join("nope.key");
        let e = load(missing.to_str().unwrap(), "").unwrap_err().to_string();
        assert!(
            e.contains("nope.key")
                && e.contains("app.signing_key_file")
                && e.contains("cannot read"),
            "{e}"
        );
        let bad = d.join("bad.key");
        std::fs::write(&bad, "hex:12\n").unwrap();
        let e = load(bad.to_str().unwrap(), "").unwrap_err().to_string();
        assert!(e.contains("bad.key") && e.contains("64 hex digits"), "{e}");
        std::fs::write(&bad, [0xff, 0xfe, 0x00]).unwrap();
        let e = load(bad.to_str().unwrap(), "").unwrap_err().to_string();
        assert!(e.contains("not text"), "{e}");
        let good = d.join("good.key");
        std::fs::write(&good, "pass\n").unwrap();
        std::fs::write(d.join("good.key.timestamp"), "soon\n").unwrap();
        let e = load(good.to_str().unwrap(), "").unwrap_err().to_string();
        assert!(
            e.contains("good.key.timestamp")
                && e.contains("app.signing_timestamp_file")
                && e.contains("`soon`"),
            "{e}"
        );
    }
}
