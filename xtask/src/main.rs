//! `cargo xtask`: the project's task runner, with no dependencies so that it builds before any
//! system library is present.
//!
//! - `cargo xtask deps`: install the Debian/Ubuntu packages the project links against (apt-get,
//!   through sudo when not root), or say exactly what to install when neither works.
//! - `cargo xtask demo [ARGS...]`: deps, then the main job (`dynland demo ARGS...`, release build).
//! - `cargo xtask test`: deps, then formatting, clippy, the flight-only build (and a check that
//!   its dependency tree holds no simulator), the whole test suite (Rust and the Python interop
//!   tests against independent peers).
//! - `cargo xtask report [SEEDS]`: deps, then the paper's experiments as campaigns (static and
//!   moving with the turbulence-aware and the standard BLSC and the hover-then-descend baseline,
//!   the truck and the bad-GPS scenario) over the held-out seeds `1000..1000 + SEEDS` (default
//!   200), then `dynland campaign report` into `docs/figures/`.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

/// Debian packages the workspace needs to build and test.
const APT_PACKAGES: &[&str] = &[
    "pkg-config",
    "cmake",
    "clang",
    "libclang-dev",
    "libopencv-dev",
    "libapriltag-dev",
    "python3-venv",
    "fonts-dejavu-core",
    // GNU parallel: the campaign-shard test runs seed-range shards through it.
    "parallel",
];

/// Python packages of the independent peers used by the interop tests.
const PY_PACKAGES: &[&str] = &["pymavlink", "mavsdk", "pupil-apriltags", "numpy", "mcap"];

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("deps") => deps(),
        Some("demo") => deps().and_then(|()| demo(&args[1..])),
        Some("test") => deps().and_then(|()| test()),
        Some("report") => deps().and_then(|()| report(args.get(1).map(String::as_str))),
        Some("help") | Some("--help") | Some("-h") | None => {
            println!("usage: cargo xtask <deps | demo [ARGS...] | test | report [SEEDS]>");
            Ok(())
        }
        Some(other) => Err(format!(
            "unknown task `{other}`; expected one of: deps, demo, test, report"
        )),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(msg) => {
            eprintln!("xtask: error: {msg}");
            ExitCode::FAILURE
        }
    }
}

fn root() -> PathBuf {
    // xtask/ lives directly under the workspace root. `cargo run` (the `cargo xtask` alias) sets
    // CARGO_MANIFEST_DIR for the process too: prefer it to the path compiled in, which is another
    // checkout's when two checkouts share a target directory and cargo reuses the binary.
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")));
    manifest
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

fn run(cmd: &mut Command) -> Result<(), String> {
    let shown = format!("{cmd:?}");
    eprintln!("xtask: running {shown}");
    let status = cmd
        .status()
        .map_err(|e| format!("could not start {shown}: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("{shown} failed with {status}"))
    }
}

fn missing_packages() -> Vec<&'static str> {
    APT_PACKAGES
        .iter()
        .copied()
        .filter(|p| {
            let out = Command::new("dpkg-query")
                .args(["-W", "-f=${Status}", p])
                .output();
            match out {
                Ok(o) => !String::from_utf8_lossy(&o.stdout).contains("install ok installed"),
                Err(_) => true,
            }
        })
        .collect()
}

fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
        .unwrap_or(false)
}

fn have(cmd: &str) -> bool {
    Command::new("sh")
        .args(["-c", &format!("command -v {cmd} >/dev/null 2>&1")])
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

/// Installs the missing system packages with apt-get (directly as root, else through sudo).
fn deps() -> Result<(), String> {
    if !have("dpkg-query") {
        eprintln!(
            "xtask: not a Debian/Ubuntu system (no dpkg-query); make sure these are installed: {}",
            APT_PACKAGES.join(" ")
        );
        return Ok(());
    }
    let missing = missing_packages();
    if missing.is_empty() {
        return Ok(());
    }
    eprintln!("xtask: missing system packages: {}", missing.join(" "));
    let prefix: Vec<&str> = if is_root() {
        vec![]
    } else if have("sudo") {
        vec!["sudo"]
    } else {
        return Err(format!(
            "system packages missing and neither root nor sudo is available; install them with:\n    apt-get install {}",
            missing.join(" ")
        ));
    };
    let apt = |args: &[&str]| {
        let mut all: Vec<&str> = prefix.clone();
        all.push("apt-get");
        all.extend_from_slice(args);
        let mut c = Command::new(all[0]);
        c.args(&all[1..]).env("DEBIAN_FRONTEND", "noninteractive");
        run(&mut c)
    };
    apt(&["update", "-qq"])?;
    let mut install = vec!["install", "-y", "-qq", "--no-install-recommends"];
    install.extend(missing.iter().copied());
    apt(&install).map_err(|e| {
        format!(
            "{e}\ninstall them by hand with: apt-get install {}",
            missing.join(" ")
        )
    })
}

fn cargo() -> Command {
    let mut c = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    c.current_dir(root());
    c
}

fn demo(args: &[String]) -> Result<(), String> {
    // The three binaries: `dynland demo` runs dynland-tools, which starts dynland-sitl and
    // flies the app's companion node against it.
    run(cargo().args([
        "build",
        "--release",
        "-p",
        "dynland",
        "-p",
        "dynland-tools",
        "-p",
        "dynland-sitl",
    ]))?;
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("target"));
    let bin = target.join("release").join("dynland");
    let mut c = Command::new(bin);
    c.arg("demo").args(args).current_dir(root());
    run(&mut c)
}

/// The campaigns of the report: (label, scenario, params, extra arguments).
const REPORT_RUNS: [(&str, &str, &str, &[&str]); 8] = [
    (
        "static-turbulent",
        "static",
        "params/static.toml",
        &["--controller", "turbulent"],
    ),
    (
        "static-standard",
        "static",
        "params/static.toml",
        &["--controller", "standard"],
    ),
    (
        "static-hover-then-descend",
        "static",
        "params/static.toml",
        &["--planner", "hover-then-descend"],
    ),
    (
        "moving-turbulent",
        "moving",
        "params/default.toml",
        &["--controller", "turbulent"],
    ),
    (
        "moving-standard",
        "moving",
        "params/default.toml",
        &["--controller", "standard"],
    ),
    (
        "moving-hover-then-descend",
        "moving",
        "params/default.toml",
        &["--planner", "hover-then-descend"],
    ),
    (
        "truck-turbulent",
        "truck",
        "params/truck.toml",
        &["--controller", "turbulent"],
    ),
    (
        "badgps-turbulent",
        "badgps",
        "params/badgps.toml",
        &["--controller", "turbulent"],
    ),
];

fn report(seeds: Option<&str>) -> Result<(), String> {
    let n: u64 = match seeds {
        Some(s) => s
            .parse()
            .map_err(|_| format!("report: SEEDS must be a whole number, got `{s}`"))?,
        None => 200,
    };
    run(cargo().args(["build", "--release", "-p", "dynland", "-p", "dynland-tools"]))?;
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("target"));
    let bin = target.join("release").join("dynland");
    let dir = root().join("out").join("report");
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut files = vec![];
    for (label, scenario, params, extra) in REPORT_RUNS {
        let out = dir.join(format!("{label}.jsonl"));
        let mut c = Command::new(&bin);
        c.args(["campaign", "--scenario", scenario, "--params", params])
            .args(extra)
            // Held-out seeds: those below 1000 are the tuning set.
            .args(["--seeds", &format!("1000..{}", 1000 + n), "--out"])
            .arg(&out)
            .current_dir(root());
        run(&mut c)?;
        files.push(out);
    }
    let mut c = Command::new(&bin);
    c.args(["campaign", "report"])
        .args(&files)
        .arg("--out")
        .arg(root().join("docs").join("figures"))
        .current_dir(root());
    run(&mut c)
}

/// The flight-only build (what a companion computer runs): `dynland` alone, and its normal
/// dependency tree must not hold the simulator.
fn flight_build() -> Result<(), String> {
    run(cargo().args(["build", "--release", "-p", "dynland", "--bin", "dynland"]))?;
    let shown = "cargo tree -e normal -p dynland --prefix none";
    eprintln!("xtask: running {shown}");
    let out = cargo()
        .args(["tree", "-e", "normal", "-p", "dynland", "--prefix", "none"])
        .output()
        .map_err(|e| format!("could not start {shown}: {e}"))?;
    if !out.status.success() {
        return Err(format!("{shown} failed with {}", out.status));
    }
    let tree = String::from_utf8_lossy(&out.stdout);
    let forbidden: Vec<&str> = tree
        .lines()
        .filter(|l| l.starts_with("dynland-sitl ") || l.starts_with("dynland-tools "))
        .collect();
    if forbidden.is_empty() {
        eprintln!("xtask: flight build ok: no simulator or tools in `dynland`'s dependency tree");
        Ok(())
    } else {
        Err(format!(
            "the flight build depends on {}: the flight crate must not carry the simulator",
            forbidden.join(", ")
        ))
    }
}

/// The Python virtual environment with the independent peers, created on first use.
fn venv() -> Result<PathBuf, String> {
    let dir = root().join(".venv");
    let py = dir.join("bin").join("python");
    if !py.exists() {
        run(Command::new("python3").args(["-m", "venv"]).arg(&dir))?;
    }
    let mut pip = Command::new(&py);
    pip.args(["-m", "pip", "install", "-q", "--disable-pip-version-check"])
        .args(PY_PACKAGES);
    run(&mut pip)?;
    Ok(py)
}

fn test() -> Result<(), String> {
    run(cargo().args(["fmt", "--all", "--", "--check"]))?;
    run(cargo().args([
        "clippy",
        "--workspace",
        "--all-targets",
        "--",
        "-D",
        "warnings",
    ]))?;
    flight_build()?;
    // Release build: the physics and planner tests run whole flights and Monte Carlo sets.
    run(cargo().args(["test", "--workspace", "--release", "--no-fail-fast"]))?;
    let interop = root().join("tests").join("interop");
    if interop.is_dir() {
        let py = venv()?;
        let mut t = Command::new(py);
        t.arg("-m")
            .arg("unittest")
            .arg("discover")
            .arg("-v")
            .arg("-s")
            .arg(&interop)
            .arg("-p")
            .arg("test_*.py")
            .current_dir(root())
            .env("DYNLAND_ROOT", root());
        run(&mut t)?;
    }
    Ok(())
}
