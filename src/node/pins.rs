//! Pinned sources: which network address may speak for the autopilot and for the ground vehicle
//! (pure: sender, address and time in, a verdict out; the shell owns the sockets).
//!
//! A MAVLink system id is a claim anyone on the network can make. Once the autopilot (or the
//! ground vehicle) has been heard from an address, or when the params name its address
//! (`app.autopilot_peer`, `app.ground_vehicle_peer`; on a `udpout:` link the autopilot's is the
//! link's peer), traffic with its system id from any other address is spoofed: counted, logged
//! at most once per [`SPOOF_LOG_PERIOD_S`] per source, and ignored.
//!
//! Before the handshake nothing tells the real autopilot from an impostor that spoke first, so
//! a second address claiming the autopilot then is a [`PinVerdict::Conflict`]: the shell refuses
//! to fly and names both addresses (and the fix: name the autopilot's address). From the
//! handshake on, the address that answered it is the autopilot's and any other is spoofed.
//! Serial links have no address: everything on them comes from the device.

use super::link::Sender;
use std::net::{IpAddr, SocketAddr};
use thiserror::Error;

/// A spoofed source is logged at most once per this period, s (with the count since).
pub const SPOOF_LOG_PERIOD_S: f64 = 5.0;

/// An address named in the params: an IP with a port, or an IP with any port.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerSpec {
    /// Exactly this address and port.
    Addr(SocketAddr),
    /// This IP address, from any port.
    Ip(IpAddr),
}

/// A peer address in the params that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error(
    "`{text}` is not an IP address or IP:PORT (IPv6 as [::1]:PORT); host names are not resolved"
)]
pub struct PeerSpecError {
    /// The text as given.
    pub text: String,
}

impl PeerSpec {
    /// Parses `""` (none: learned from the first message), `IP`, `IP:PORT` or `[IPv6]:PORT`.
    pub fn parse(text: &str) -> Result<Option<PeerSpec>, PeerSpecError> {
        let t = text.trim();
        if t.is_empty() {
            return Ok(None);
        }
        let err = || PeerSpecError {
            text: text.to_string(),
        };
        if let Ok(a) = t.parse::<SocketAddr>() {
            return Ok(Some(PeerSpec::Addr(a)));
        }
        let ip = t
            .strip_prefix('[')
            .and_then(|x| x.strip_suffix(']'))
            .unwrap_or(t);
        ip.parse::<IpAddr>()
            .map(|ip| Some(PeerSpec::Ip(ip)))
            .map_err(|_| err())
    }

    /// Whether `addr` is this peer.
    pub fn matches(&self, addr: &SocketAddr) -> bool {
        match self {
            PeerSpec::Addr(a) => a == addr,
            PeerSpec::Ip(ip) => addr.ip() == *ip,
        }
    }
}

impl std::fmt::Display for PeerSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PeerSpec::Addr(a) => write!(f, "{a}"),
            PeerSpec::Ip(ip) => write!(f, "{ip} (any port)"),
        }
    }
}

/// What to do with one message.
#[derive(Debug, Clone, PartialEq)]
pub enum PinVerdict {
    /// From the pinned (or a newly pinned) address, or from a sender that is not pinned
    /// (foreign ids, serial links): hand it on.
    Accept,
    /// The system id of a pinned source from another address: count and drop; `log` is the
    /// rate-limited line to log, when due.
    Spoofed {
        /// The line to log now, if due.
        log: Option<String>,
    },
    /// Before the handshake, a second address claims the autopilot: refuse to fly.
    Conflict {
        /// The address heard first.
        first: SocketAddr,
        /// The other address.
        second: SocketAddr,
        /// The whole message for the log and the report (both addresses, and the fix).
        message: String,
    },
}

/// One pinned source.
#[derive(Debug, Clone)]
struct Pin {
    /// `autopilot` or `ground vehicle`, for the log.
    what: &'static str,
    /// The params key that names it.
    key: &'static str,
    sysid: u8,
    named: Option<PeerSpec>,
    learned: Option<SocketAddr>,
    spoofed: u64,
    since_log: u64,
    last_log_s: Option<f64>,
}

impl Pin {
    fn new(what: &'static str, key: &'static str, sysid: u8, named: Option<PeerSpec>) -> Self {
        Self {
            what,
            key,
            sysid,
            named,
            learned: None,
            spoofed: 0,
            since_log: 0,
            last_log_s: None,
        }
    }

    fn check(&mut self, now_s: f64, from: SocketAddr, conflict_is_fatal: bool) -> PinVerdict {
        let pinned = match (self.named, self.learned) {
            (Some(spec), _) if spec.matches(&from) => {
                self.learned.get_or_insert(from);
                return PinVerdict::Accept;
            }
            (Some(spec), _) => spec.to_string(),
            (None, None) => {
                self.learned = Some(from);
                return PinVerdict::Accept;
            }
            (None, Some(a)) if a == from => return PinVerdict::Accept,
            (None, Some(first)) if conflict_is_fatal => {
                let message = format!(
                    "two addresses claim the {} (system id {}): {first} (heard first) and {from}; \
                     not flying, since either may be an impostor: name the {}'s address in the \
                     params (`{} = \"IP:PORT\"`, or --autopilot-peer IP:PORT) so that only it is \
                     listened to",
                    self.what, self.sysid, self.what, self.key
                );
                return PinVerdict::Conflict {
                    first,
                    second: from,
                    message,
                };
            }
            (None, Some(a)) => a.to_string(),
        };
        self.spoofed += 1;
        self.since_log += 1;
        let due = self
            .last_log_s
            .is_none_or(|t| now_s - t >= SPOOF_LOG_PERIOD_S);
        let log = due.then(|| {
            let line = format!(
                "{} message(s) with the {}'s system id {} from {from}, not its pinned address \
                 {pinned}: ignored as spoofed ({} in all)",
                self.since_log, self.what, self.sysid, self.spoofed
            );
            self.since_log = 0;
            self.last_log_s = Some(now_s);
            line
        });
        PinVerdict::Spoofed { log }
    }
}

/// The pinned sources of one link (see the module documentation).
#[derive(Debug, Clone)]
pub struct SourcePins {
    autopilot: Pin,
    ground_vehicle: Pin,
}

/// A snapshot for the log and the report.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct PinStatus {
    /// The autopilot's address, once known.
    pub autopilot: Option<SocketAddr>,
    /// The ground vehicle's address, once known.
    pub ground_vehicle: Option<SocketAddr>,
    /// Messages dropped as spoofed (both sources).
    pub spoofed: u64,
}

impl SourcePins {
    /// Pins for a link: the autopilot's and the ground vehicle's system ids and the addresses
    /// named for them (None: learned from the first message).
    pub fn new(
        autopilot_sysid: u8,
        autopilot: Option<PeerSpec>,
        ground_vehicle_sysid: u8,
        ground_vehicle: Option<PeerSpec>,
    ) -> Self {
        Self {
            autopilot: Pin::new(
                "autopilot",
                "app.autopilot_peer",
                autopilot_sysid,
                autopilot,
            ),
            ground_vehicle: Pin::new(
                "ground vehicle",
                "app.ground_vehicle_peer",
                ground_vehicle_sysid,
                ground_vehicle,
            ),
        }
    }

    /// Back to nothing learned (the named addresses stay).
    pub fn reset(&mut self) {
        for p in [&mut self.autopilot, &mut self.ground_vehicle] {
            p.learned = None;
            p.spoofed = 0;
            p.since_log = 0;
            p.last_log_s = None;
        }
    }

    /// One message classified as `sender`, from `from` (None: a serial link) at shell time
    /// `now_s`. `before_handshake`: a second claimant of the autopilot is a conflict (nothing
    /// was sent to arm it yet), else it is spoofed.
    pub fn check(
        &mut self,
        now_s: f64,
        sender: Sender,
        from: Option<SocketAddr>,
        before_handshake: bool,
    ) -> PinVerdict {
        let Some(from) = from else {
            return PinVerdict::Accept;
        };
        match sender {
            Sender::Autopilot => self.autopilot.check(now_s, from, before_handshake),
            // A ground vehicle's impostor cannot make the app arm: spoofed, never a conflict.
            Sender::GroundVehicle => self.ground_vehicle.check(now_s, from, false),
            Sender::Foreign => PinVerdict::Accept,
        }
    }

    /// The addresses known and the spoofed count.
    pub fn status(&self) -> PinStatus {
        PinStatus {
            autopilot: self.autopilot.learned,
            ground_vehicle: self.ground_vehicle.learned,
            spoofed: self.autopilot.spoofed + self.ground_vehicle.spoofed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn addr(port: u16) -> Option<SocketAddr> {
        Some(SocketAddr::from(([127, 0, 0, 1], port)))
    }

    #[test]
    fn given_peer_texts_then_parsed_or_refused() {
        assert_eq!(PeerSpec::parse("").unwrap(), None);
        assert_eq!(
            PeerSpec::parse("127.0.0.1:14580").unwrap(),
            Some(PeerSpec::Addr(addr(14580).unwrap()))
        );
        assert_eq!(
            PeerSpec::parse("10.0.0.2").unwrap(),
            Some(PeerSpec::Ip([10, 0, 0, 2].into()))
        );
        assert!(matches!(
            PeerSpec::parse("[::1]:5").unwrap(),
            Some(PeerSpec::Addr(_))
        ));
        assert!(matches!(
            PeerSpec::parse("[::1]").unwrap(),
            Some(PeerSpec::Ip(_))
        ));
        assert!(PeerSpec::parse("px4.local:14580").is_err());
        assert!(PeerSpec::parse("127.0.0.1:99999").is_err());
    }

    #[test]
    fn given_an_autopilot_heard_in_flight_then_its_id_from_elsewhere_is_spoofed_and_logged_rarely()
    {
        // Given the autopilot heard from port 1000
        let mut pins = SourcePins::new(1, None, 2, None);
        assert_eq!(
            pins.check(0.0, Sender::Autopilot, addr(1000), false),
            PinVerdict::Accept
        );
        // When its id comes from port 2000 in flight, 100 times in 1 s
        let mut logs = 0;
        for k in 0..100 {
            match pins.check(
                1.0 + f64::from(k) * 0.01,
                Sender::Autopilot,
                addr(2000),
                false,
            ) {
                PinVerdict::Spoofed { log } => logs += usize::from(log.is_some()),
                v => panic!("{v:?}"),
            }
        }
        // Then every one is spoofed, logged once; the pinned address is still accepted
        assert_eq!(logs, 1);
        assert_eq!(pins.status().spoofed, 100);
        assert_eq!(
            pins.check(2.5, Sender::Autopilot, addr(1000), false),
            PinVerdict::Accept
        );
        // And the next log line, 5 s later, carries the count since the last one
        match pins.check(6.1, Sender::Autopilot, addr(2000), false) {
            PinVerdict::Spoofed { log: Some(l) } => assert!(l.starts_with("100 message"), "{l}"),
            v => panic!("{v:?}"),
        }
    }

    #[test]
    fn given_two_claimants_before_the_handshake_then_a_conflict_naming_both() {
        let mut pins = SourcePins::new(1, None, 2, None);
        pins.check(0.0, Sender::Autopilot, addr(1000), true);
        match pins.check(0.1, Sender::Autopilot, addr(2000), true) {
            PinVerdict::Conflict {
                first,
                second,
                message,
            } => {
                assert_eq!((Some(first), Some(second)), (addr(1000), addr(2000)));
                assert!(
                    message.contains("127.0.0.1:1000")
                        && message.contains("127.0.0.1:2000")
                        && message.contains("app.autopilot_peer"),
                    "{message}"
                );
            }
            v => panic!("{v:?}"),
        }
    }

    #[test]
    fn given_a_named_peer_then_only_it_is_heard_and_no_conflict_arises() {
        // Given the autopilot named as 127.0.0.1 (any port), an impostor elsewhere first
        let spec = PeerSpec::parse("127.0.0.2").unwrap();
        let mut pins = SourcePins::new(1, spec, 2, None);
        assert!(matches!(
            pins.check(0.0, Sender::Autopilot, addr(1000), true),
            PinVerdict::Spoofed { log: Some(_) }
        ));
        let real = Some(SocketAddr::from(([127, 0, 0, 2], 14580)));
        assert_eq!(
            pins.check(0.1, Sender::Autopilot, real, true),
            PinVerdict::Accept
        );
        assert_eq!(pins.status().autopilot, real);
    }

    #[test]
    fn given_the_ground_vehicle_and_others_then_pinned_apart_and_serial_always_accepted() {
        let mut pins = SourcePins::new(1, None, 2, None);
        assert_eq!(
            pins.check(0.0, Sender::GroundVehicle, addr(3000), true),
            PinVerdict::Accept
        );
        // A second ground-vehicle address is spoofed even before the handshake (no conflict).
        assert!(matches!(
            pins.check(0.0, Sender::GroundVehicle, addr(3001), true),
            PinVerdict::Spoofed { .. }
        ));
        assert_eq!(
            pins.check(0.0, Sender::Foreign, addr(4000), true),
            PinVerdict::Accept
        );
        assert_eq!(
            pins.check(0.0, Sender::Autopilot, None, true),
            PinVerdict::Accept
        );
        pins.reset();
        assert_eq!(pins.status(), PinStatus::default());
    }
}
