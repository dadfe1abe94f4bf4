//! Real PX4 SITL firmware as a child process, flown by `dynland-sitl --px4-sim`: a private
//! root file system (the build's `etc/` tree linked file by file, plus dynland's airframe) and a
//! fresh working directory per run, so that PX4's own tree is never modified and every run starts
//! from its default parameters.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// dynland's airframe for the paper's vehicle (`sitl/px4/`; how it was derived is in the file).
pub const AIRFRAME: &str = include_str!("../../sitl/px4/22564_dynland_quad");
/// Its file name in `etc/init.d-posix/airframes/` (SYS_AUTOSTART = 22564).
pub const AIRFRAME_FILE: &str = "22564_dynland_quad";
/// Its SYS_AUTOSTART id.
pub const AIRFRAME_ID: u32 = 22564;

/// Errors of the PX4 runner.
#[derive(Debug, thiserror::Error)]
pub enum Px4Error {
    /// The build is not where it was said to be.
    #[error("{dir}: no PX4 SITL build (expected {bin}; build px4_sitl_default first)")]
    NoBuild {
        /// The PX4 source tree given.
        dir: String,
        /// The binary looked for.
        bin: String,
    },
    /// A file operation on the private root file system failed.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Px4Error + '_ {
    move |source| Px4Error::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Ports of PX4 SITL instance `n` (PX4's `px4-rc.mavlink` and `px4-rc.mavlinksim`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Px4Ports {
    /// TCP port its simulator_mavlink connects to: 4560 + n.
    pub simulator: u16,
    /// UDP port it sends the offboard link to (the companion's): 14540 + n.
    pub offboard_remote: u16,
}

impl Px4Ports {
    /// The ports of instance `n`.
    pub fn of_instance(n: u16) -> Self {
        Self {
            simulator: 4560 + n,
            offboard_remote: 14540 + n,
        }
    }
}

/// A running PX4 SITL; stopped (SIGINT, then SIGKILL after 3 s) when dropped.
#[derive(Debug)]
pub struct Px4Process {
    child: Child,
    /// Its console log.
    pub log: PathBuf,
    /// Its working directory (parameters, ULog under `log/`).
    pub work_dir: PathBuf,
}

/// Links every file of `src` into `dst` (directories are created), as `cp -rs`.
fn link_tree(src: &Path, dst: &Path) -> Result<(), Px4Error> {
    std::fs::create_dir_all(dst).map_err(io(dst))?;
    for entry in std::fs::read_dir(src).map_err(io(src))? {
        let entry = entry.map_err(io(src))?;
        let from = entry.path();
        let to = dst.join(entry.file_name());
        let meta = std::fs::metadata(&from).map_err(io(&from))?;
        if meta.is_dir() {
            link_tree(&from, &to)?;
        } else {
            std::os::unix::fs::symlink(&from, &to).map_err(io(&to))?;
        }
    }
    Ok(())
}

impl Px4Process {
    /// Starts PX4 SITL from the source tree `px4_dir` (holding `build/px4_sitl_default`) as
    /// instance `instance`, with dynland's airframe, in `run_dir` (wiped first). No RC and no GCS
    /// expected (COM_RC_IN_MODE 4, NAV_DLL_ACT 0, COM_RCL_EXCEPT 4, as `../shared/px4-sitl`'s
    /// start script); PX4_SIMULATOR unset, so that its simulator_mavlink connects to
    /// `dynland-sitl --px4-sim` on 4560 + instance.
    pub fn start(px4_dir: &Path, instance: u16, run_dir: &Path) -> Result<Self, Px4Error> {
        let build = px4_dir.join("build/px4_sitl_default");
        let bin = build.join("bin/px4");
        if !bin.is_file() {
            return Err(Px4Error::NoBuild {
                dir: px4_dir.display().to_string(),
                bin: bin.display().to_string(),
            });
        }
        if run_dir.exists() {
            std::fs::remove_dir_all(run_dir).map_err(io(run_dir))?;
        }
        let etc = run_dir.join("etc");
        let build_etc = std::fs::canonicalize(build.join("etc")).map_err(io(&build))?;
        link_tree(&build_etc, &etc)?;
        let airframe = etc.join("init.d-posix/airframes").join(AIRFRAME_FILE);
        std::fs::write(&airframe, AIRFRAME).map_err(io(&airframe))?;
        let work_dir = run_dir.join("work");
        std::fs::create_dir_all(&work_dir).map_err(io(&work_dir))?;
        let log = run_dir.join("px4.log");
        let out = std::fs::File::create(&log).map_err(io(&log))?;
        let err = out.try_clone().map_err(io(&log))?;
        let etc_abs = std::fs::canonicalize(&etc).map_err(io(&etc))?;
        let work_abs = std::fs::canonicalize(&work_dir).map_err(io(&work_dir))?;
        let mut cmd = Command::new(&bin);
        cmd.arg("-d")
            .arg("-w")
            .arg(&work_abs)
            .arg("-i")
            .arg(instance.to_string())
            .arg(&etc_abs)
            .current_dir(&work_abs)
            .env("PX4_SYS_AUTOSTART", AIRFRAME_ID.to_string())
            .env_remove("PX4_SIMULATOR")
            .env_remove("PX4_SIM_MODEL")
            .env("PX4_PARAM_COM_RC_IN_MODE", "4")
            .env("PX4_PARAM_NAV_DLL_ACT", "0")
            .env("PX4_PARAM_COM_RCL_EXCEPT", "4")
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err);
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        let child = cmd.spawn().map_err(io(&bin))?;
        Ok(Self {
            child,
            log,
            work_dir,
        })
    }

    /// Whether it is still running.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// The newest ULog it wrote, if any.
    pub fn ulog(&self) -> Option<PathBuf> {
        let mut best: Option<(std::time::SystemTime, PathBuf)> = None;
        let root = self.work_dir.join("log");
        for day in std::fs::read_dir(&root).ok()?.flatten() {
            for f in std::fs::read_dir(day.path()).ok()?.flatten() {
                let p = f.path();
                if p.extension().is_some_and(|e| e == "ulg") {
                    if let Ok(m) = f.metadata().and_then(|m| m.modified()) {
                        if best.as_ref().is_none_or(|(t, _)| m > *t) {
                            best = Some((m, p));
                        }
                    }
                }
            }
        }
        best.map(|(_, p)| p)
    }

    /// Stops it: SIGINT (PX4 closes its log), SIGKILL if still there after 3 s.
    pub fn stop(&mut self) {
        if !self.running() {
            return;
        }
        let pid = self.child.id().to_string();
        let _ = Command::new("kill").args(["-INT", &pid]).status();
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(3) {
            if !self.running() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Px4Process {
    fn drop(&mut self) {
        self.stop();
    }
}
