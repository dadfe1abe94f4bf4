//! The app's MAVLink link transports: UDP in/out on 127.0.0.1, serial over a pseudo-terminal
//! pair, the stream reassembler, and link URL parsing.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use dynland::app::transport::{Link, LinkUrl, StreamReassembler};
use dynland::node::link::{self, LinkCounters};
use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;
use rand::{Rng, SeedableRng};
use std::io::{Read, Write};
use std::net::SocketAddr;
use std::time::Duration;
use tokio::net::UdpSocket;
use tokio::time::timeout;

type Msgs = Vec<(MavHeader, MavMessage)>;

const WAIT: Duration = Duration::from_secs(5);

fn frame(seq: u8) -> Vec<u8> {
    let mut buf = vec![];
    link::encode(&mut buf, 1, seq, &link::heartbeat()).unwrap();
    buf
}

fn sequences(out: &Msgs) -> Vec<u8> {
    out.iter()
        .map(|(h, m)| {
            assert!(matches!(m, MavMessage::HEARTBEAT(_)), "{m:?}");
            h.sequence
        })
        .collect()
}

// ---------------------------------------------------------------- UDP

#[tokio::test]
async fn given_udpin_when_first_datagram_arrives_then_its_sender_is_the_peer_answered() {
    let mut link = Link::open(&LinkUrl::parse("udpin:127.0.0.1:0").unwrap())
        .await
        .unwrap();
    let local = link.local_addr().unwrap();
    assert_ne!(local.port(), 0);
    assert!(!link.has_peer());
    assert_eq!(link.peer(), None);

    // Before a peer is known, sends are dropped (and counted), not errors.
    link.send(&frame(0)).await.unwrap();
    assert_eq!(link.dropped_without_peer(), 1);

    let autopilot = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    autopilot.send_to(&frame(5), local).await.unwrap();
    let (mut out, mut counters) = (Msgs::new(), LinkCounters::default());
    let from = timeout(WAIT, link.recv(&mut out, &mut counters))
        .await
        .unwrap()
        .unwrap()
        .unwrap();
    assert_eq!(from, autopilot.local_addr().unwrap());
    assert_eq!(sequences(&out), [5]);
    assert_eq!((counters.datagrams, counters.messages), (1, 1));

    link.set_peer(from);
    assert!(link.has_peer());
    assert_eq!(link.peer(), Some(from));
    link.send(&frame(9)).await.unwrap();
    let mut rx = [0u8; 512];
    let (n, from_link) = timeout(WAIT, autopilot.recv_from(&mut rx))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(from_link, local);
    assert_eq!(&rx[..n], &frame(9)[..]);
    assert_eq!(link.dropped_without_peer(), 1);

    // A garbage datagram is counted and yields nothing.
    out.clear();
    autopilot.send_to(&[0xAA; 32], local).await.unwrap();
    timeout(WAIT, link.recv(&mut out, &mut counters))
        .await
        .unwrap()
        .unwrap();
    assert!(out.is_empty());
    assert_eq!(counters.garbage_datagrams, 1);
}

#[tokio::test]
async fn given_udpout_then_it_sends_to_its_peer_and_receives_the_answer() {
    let autopilot = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let url = LinkUrl::UdpOut(autopilot.local_addr().unwrap());
    let mut link = Link::open(&url).await.unwrap();
    assert!(link.has_peer());
    assert_eq!(link.peer(), Some(autopilot.local_addr().unwrap()));
    assert_eq!(link.url(), &url);

    link.send(&frame(3)).await.unwrap();
    let mut rx = [0u8; 512];
    let (n, from) = timeout(WAIT, autopilot.recv_from(&mut rx))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(&rx[..n], &frame(3)[..]);
    assert_eq!(from.port(), link.local_addr().unwrap().port());

    // Two frames in one datagram.
    let mut two = frame(4);
    two.extend_from_slice(&frame(6));
    autopilot.send_to(&two, from).await.unwrap();
    let (mut out, mut counters) = (Msgs::new(), LinkCounters::default());
    let sender = timeout(WAIT, link.recv(&mut out, &mut counters))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(sender, Some(autopilot.local_addr().unwrap()));
    assert_eq!(sequences(&out), [4, 6]);
}

// ---------------------------------------------------------------- serial over a pty

/// A pty pair: the master end as a blocking file, and the slave's device path.
struct Pty {
    master: std::fs::File,
    path: String,
    // Kept open so that the master never reads EIO for want of a slave.
    _slave: std::os::fd::OwnedFd,
}

fn pty() -> Pty {
    use nix::sys::termios::{cfmakeraw, tcgetattr, tcsetattr, SetArg};
    let p = nix::pty::openpty(None, None).unwrap();
    // Raw mode (no echo, no CR/LF translation, no line editing) on the shared line discipline.
    let mut t = tcgetattr(&p.master).unwrap();
    cfmakeraw(&mut t);
    tcsetattr(&p.master, SetArg::TCSANOW, &t).unwrap();
    let path = nix::unistd::ttyname(&p.slave).unwrap();
    Pty {
        master: std::fs::File::from(p.master),
        path: path.to_str().unwrap().to_string(),
        _slave: p.slave,
    }
}

async fn open_serial(pty: &Pty) -> Link {
    let url = LinkUrl::parse(&format!("serial:{}:921600", pty.path)).unwrap();
    let link = Link::open(&url).await.unwrap();
    assert!(link.has_peer());
    assert_eq!(link.peer(), None);
    assert_eq!(link.local_addr(), None);
    link
}

/// Receives until `n` messages or `WAIT`.
async fn recv_until(link: &mut Link, out: &mut Msgs, counters: &mut LinkCounters, n: usize) {
    let deadline = tokio::time::Instant::now() + WAIT;
    while out.len() < n {
        let r = tokio::time::timeout_at(deadline, link.recv(out, counters))
            .await
            .unwrap_or_else(|_| panic!("only {} of {n} messages: {counters:?}", out.len()));
        assert_eq!(r.unwrap(), None);
    }
}

/// Receives until nothing more arrives for 100 ms.
async fn drain(link: &mut Link, out: &mut Msgs, counters: &mut LinkCounters) {
    while let Ok(r) = timeout(Duration::from_millis(100), link.recv(out, counters)).await {
        assert_eq!(r.unwrap(), None);
    }
}

#[tokio::test]
async fn given_serial_frames_split_across_reads_and_garbage_then_exactly_the_valid_ones() {
    let mut pty = pty();
    let mut link = open_serial(&pty).await;
    let (mut out, mut counters) = (Msgs::new(), LinkCounters::default());

    // Half a frame: read, kept, nothing parsed, not garbage.
    let f1 = frame(1);
    pty.master.write_all(&f1[..f1.len() / 2]).unwrap();
    timeout(WAIT, link.recv(&mut out, &mut counters))
        .await
        .unwrap()
        .unwrap();
    assert!(out.is_empty());
    assert_eq!(counters.garbage_datagrams, 0);
    assert!(
        timeout(
            Duration::from_millis(100),
            link.recv(&mut out, &mut counters)
        )
        .await
        .is_err(),
        "nothing more to read"
    );

    // The rest, then garbage: noise, a bogus MAVLink 2 header with a bad CRC, a truncated
    // frame; then a frame split in two writes, and a last whole frame.
    tokio::time::sleep(Duration::from_millis(20)).await;
    pty.master.write_all(&f1[f1.len() / 2..]).unwrap();
    recv_until(&mut link, &mut out, &mut counters, 1).await;
    assert_eq!(sequences(&out), [1]);

    let mut garbage = vec![0x00, 0x55, 0xAA, 0x13, 0x37];
    garbage.extend_from_slice(&[0xFD, 0x01, 0x00, 0, 0, 1, 1, 0, 0, 0, 0x42, 0x12, 0x34]);
    let f9 = frame(9);
    garbage.extend_from_slice(&f9[..f9.len() - 4]);
    pty.master.write_all(&garbage).unwrap();
    let f2 = frame(2);
    pty.master.write_all(&f2[..5]).unwrap();
    // Read all of that: no message, bytes discarded (a garbage read), the head of f2 kept.
    drain(&mut link, &mut out, &mut counters).await;
    assert_eq!(out.len(), 1);
    assert!(counters.garbage_datagrams >= 1, "{counters:?}");
    pty.master.write_all(&f2[5..]).unwrap();
    pty.master.write_all(&frame(3)).unwrap();
    recv_until(&mut link, &mut out, &mut counters, 3).await;
    assert_eq!(sequences(&out), [1, 2, 3]);
    assert_eq!(counters.messages, 3);
    assert!(counters.datagrams >= 3, "{counters:?}");
    assert!(link.discarded_bytes() >= garbage.len() as u64 - 4);

    // Nothing more (no duplicate, nothing left over).
    assert!(timeout(
        Duration::from_millis(100),
        link.recv(&mut out, &mut counters)
    )
    .await
    .is_err());
    assert_eq!(out.len(), 3);
}

#[tokio::test]
async fn given_serial_link_when_sending_then_the_bytes_arrive_on_the_master() {
    let pty = pty();
    let mut link = open_serial(&pty).await;
    let mut bytes = frame(7);
    bytes.extend_from_slice(&frame(8));
    link.send(&bytes).await.unwrap();
    let mut master = pty.master.try_clone().unwrap();
    let n = bytes.len();
    let got = timeout(
        WAIT,
        tokio::task::spawn_blocking(move || {
            let mut got = vec![0u8; n];
            master.read_exact(&mut got).unwrap();
            got
        }),
    )
    .await
    .unwrap()
    .unwrap();
    assert_eq!(got, bytes);
}

#[tokio::test]
async fn given_serial_recv_cancelled_by_select_then_no_byte_is_lost() {
    let pty = pty();
    let mut link = open_serial(&pty).await;
    let mut stream = vec![];
    for seq in 0..20 {
        stream.extend_from_slice(&frame(seq));
    }
    // A writer dribbling the stream a few bytes at a time.
    let mut master = pty.master.try_clone().unwrap();
    let bytes = stream.clone();
    let writer = std::thread::spawn(move || {
        for chunk in bytes.chunks(7) {
            master.write_all(chunk).unwrap();
            std::thread::sleep(Duration::from_micros(300));
        }
    });
    let (mut out, mut counters) = (Msgs::new(), LinkCounters::default());
    let mut tick = tokio::time::interval(Duration::from_micros(100));
    let deadline = tokio::time::Instant::now() + WAIT;
    let mut cancelled = 0u32;
    while out.len() < 20 && tokio::time::Instant::now() < deadline {
        tokio::select! {
            r = link.recv(&mut out, &mut counters) => assert_eq!(r.unwrap(), None),
            _ = tick.tick() => cancelled += 1,
        }
    }
    writer.join().unwrap();
    assert_eq!(sequences(&out), (0..20).collect::<Vec<u8>>());
    assert_eq!(counters.garbage_datagrams, 0);
    assert!(cancelled > 0);
}

#[tokio::test]
async fn given_a_missing_serial_device_then_open_fails_naming_the_url() {
    let url = LinkUrl::parse("serial:/dev/does-not-exist-dynland:57600").unwrap();
    let e = Link::open(&url).await.unwrap_err().to_string();
    assert!(
        e.contains("serial:/dev/does-not-exist-dynland:57600"),
        "{e}"
    );
}

// ---------------------------------------------------------------- the reassembler

/// A stream of frames and garbage, cut at random, parses as the whole does in one datagram.
#[test]
fn given_random_chunks_then_the_reassembler_agrees_with_the_datagram_parser() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut total = (0, 0);
    for _ in 0..50 {
        let mut stream = vec![];
        let mut expected = vec![];
        for seq in 0..30u8 {
            match rng.random_range(0..4) {
                0 => {
                    let n = rng.random_range(1..40);
                    stream.extend((0..n).map(|_| rng.random::<u8>()));
                }
                1 => {
                    // A corrupted frame (one payload byte flipped): bad CRC.
                    let mut f = frame(seq);
                    let i = rng.random_range(10..f.len() - 2);
                    f[i] ^= 0x5A;
                    stream.extend_from_slice(&f);
                }
                _ => {
                    stream.extend_from_slice(&frame(seq));
                    expected.push(seq);
                }
            }
        }
        // The reference: the whole stream as one datagram.
        let mut whole = Msgs::new();
        link::parse_datagram(&stream, &mut whole, &mut LinkCounters::default());

        let mut r = StreamReassembler::new();
        let (mut out, mut counters) = (Msgs::new(), LinkCounters::default());
        let mut rest = &stream[..];
        let mut reads = 0;
        while !rest.is_empty() {
            let n = rng.random_range(1..=rest.len().min(64));
            r.push(&rest[..n], &mut out, &mut counters);
            rest = &rest[n..];
            reads += 1;
        }
        assert_eq!(counters.datagrams, reads);
        assert_eq!(counters.messages, out.len() as u64);
        assert_eq!(
            out.iter().map(|(h, _)| h.sequence).collect::<Vec<_>>(),
            whole.iter().map(|(h, _)| h.sequence).collect::<Vec<_>>()
        );
        // Every frame written whole is found unless garbage before it, by chance, looks like
        // the header of a frame longer than what is left of the stream.
        total.0 += expected.len();
        total.1 += out.len();
        assert!(r.buffered() < mavlink::consts::MAX_FRAME_SIZE);
    }
    assert!(total.1 * 10 >= total.0 * 9, "{total:?}");
}

#[test]
fn given_byte_by_byte_feed_then_each_frame_once_and_no_garbage() {
    let mut r = StreamReassembler::new();
    let (mut out, mut counters) = (Msgs::new(), LinkCounters::default());
    let mut stream = frame(1);
    stream.extend_from_slice(&frame(2));
    for b in &stream {
        r.push(std::slice::from_ref(b), &mut out, &mut counters);
    }
    assert_eq!(sequences(&out), [1, 2]);
    assert_eq!(counters.garbage_datagrams, 0);
    assert_eq!(r.buffered(), 0);
    assert_eq!(r.discarded_bytes(), 0);

    // Pure garbage: discarded, counted once per read.
    r.push(&[0x11; 10], &mut out, &mut counters);
    assert_eq!(counters.garbage_datagrams, 1);
    assert_eq!(r.discarded_bytes(), 10);
    assert_eq!(r.buffered(), 0);
}

#[test]
fn given_mavlink1_frame_then_parsed() {
    let mut buf = vec![];
    let header = MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 42,
    };
    mavlink::write_v1_msg(&mut buf, header, &link::heartbeat()).unwrap();
    let mut r = StreamReassembler::new();
    let (mut out, mut counters) = (Msgs::new(), LinkCounters::default());
    r.push(&buf[..3], &mut out, &mut counters);
    assert!(out.is_empty());
    r.push(&buf[3..], &mut out, &mut counters);
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].0, header);
}

// ---------------------------------------------------------------- URLs

#[test]
fn given_valid_urls_then_parsed_and_displayed_back() {
    let cases: [(&str, LinkUrl); 5] = [
        (
            "udpin:0.0.0.0:14540",
            LinkUrl::UdpIn("0.0.0.0:14540".parse().unwrap()),
        ),
        (
            "udpout:127.0.0.1:14580",
            LinkUrl::UdpOut("127.0.0.1:14580".parse().unwrap()),
        ),
        (
            "udpin:[::1]:14550",
            LinkUrl::UdpIn("[::1]:14550".parse().unwrap()),
        ),
        (
            "serial:/dev/ttyAMA0:921600",
            LinkUrl::Serial {
                device: "/dev/ttyAMA0".into(),
                baud: 921_600,
            },
        ),
        (
            "serial:/dev/serial/by-id/usb-3D_Robotics:if00:57600",
            LinkUrl::Serial {
                device: "/dev/serial/by-id/usb-3D_Robotics:if00".into(),
                baud: 57_600,
            },
        ),
    ];
    for (text, url) in cases {
        assert_eq!(LinkUrl::parse(text).unwrap(), url, "{text}");
        assert_eq!(url.to_string(), text);
        assert_eq!(text.parse::<LinkUrl>().unwrap(), url);
    }
    let a: SocketAddr = "10.0.0.2:14550".parse().unwrap();
    assert_eq!(LinkUrl::UdpOut(a).to_string(), "udpout:10.0.0.2:14550");
}

#[test]
fn given_invalid_urls_then_refused_with_the_url_the_problem_and_the_accepted_forms() {
    let cases = [
        ("tcp:127.0.0.1:5760", "unknown scheme `tcp:`"),
        ("", "no scheme"),
        ("/dev/ttyAMA0", "no scheme"),
        ("udpin:127.0.0.1", "missing `:PORT`"),
        ("udpin:127.0.0.1:", "missing the port"),
        ("udpin:127.0.0.1:70000", "port `70000`"),
        ("udpin:127.0.0.1:abc", "port `abc`"),
        ("udpin::14540", "missing the IP address"),
        ("udpin:localhost:14540", "not an IP address"),
        ("udpin:::1:14540", "in brackets"),
        ("udpout:127.0.0.1:0", "not 0"),
        ("udpout:0.0.0.0:14550", "unspecified"),
        ("serial:/dev/ttyAMA0", "missing `:BAUD`"),
        ("serial:/dev/ttyAMA0:", "missing the baud"),
        ("serial::921600", "missing the device"),
        (
            "serial:/dev/ttyAMA0:92160",
            "baud `92160` is not a standard rate",
        ),
        ("serial:/dev/ttyAMA0:0", "baud `0`"),
        ("serial:/dev/ttyAMA0:fast", "baud `fast`"),
    ];
    for (text, problem) in cases {
        let e = LinkUrl::parse(text).unwrap_err();
        assert_eq!(e.url, text);
        let msg = e.to_string();
        assert!(msg.contains(problem), "{text}: {msg}");
        assert!(msg.contains(&format!("`{text}`")), "{msg}");
        assert!(
            msg.contains("udpin:IP:PORT")
                && msg.contains("udpout:IP:PORT")
                && msg.contains("serial:DEVICE:BAUD"),
            "{msg}"
        );
    }
}
