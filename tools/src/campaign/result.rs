//! What one in-process flight produces: the campaign's JSON line ([`RunResult`]) and the
//! per-tick and per-measurement traces (`--trace-dir`), as named types.

use serde::{Deserialize, Serialize};

/// How a run ended: the world's truth when it decided, else what the app did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunOutcome {
    /// On the deck within the limits (world truth).
    Landed,
    /// Into the plate, the ground, off the deck or too fast (world truth).
    Crashed,
    /// The scenario's time limit passed (world truth), or nothing decided it.
    Timeout,
    /// The app handed the vehicle back to the autopilot before the world decided.
    HandedBack,
    /// OFFBOARD or arming was refused.
    HandshakeFailed,
    /// The pilot or the autopilot took the vehicle (a mode change the app did not ask for).
    TakenOver,
    /// The run could not be set up or stepped (a configuration or simulator error).
    Error,
}

impl RunOutcome {
    /// Its name in the JSON lines and summaries.
    pub fn name(self) -> &'static str {
        match self {
            RunOutcome::Landed => "landed",
            RunOutcome::Crashed => "crashed",
            RunOutcome::Timeout => "timeout",
            RunOutcome::HandedBack => "handed_back",
            RunOutcome::HandshakeFailed => "handshake_failed",
            RunOutcome::TakenOver => "taken_over",
            RunOutcome::Error => "error",
        }
    }
}

impl std::fmt::Display for RunOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A platform state in a trace: position north, east (m), speed (m/s), heading (rad).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PlatformTrace {
    /// North, m.
    pub n_m: f64,
    /// East, m.
    pub e_m: f64,
    /// Speed, m/s.
    pub speed_mps: f64,
    /// Heading, rad.
    pub heading_rad: f64,
}

impl PlatformTrace {
    /// All NaN (no estimate).
    pub const NONE: Self = Self {
        n_m: f64::NAN,
        e_m: f64::NAN,
        speed_mps: f64::NAN,
        heading_rad: f64::NAN,
    };
}

/// The accepted replan of a traced tick (all NaN when none).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ReplanTrace {
    /// Target position, NED, m.
    pub target_p_ned_m: [f64; 3],
    /// Lead time of the target prediction, s.
    pub lead_time_s: f64,
    /// Horizon, steps.
    pub steps: f64,
    /// 1 for a minimum-time plan, 0 for minimum jerk.
    pub min_time: f64,
}

impl ReplanTrace {
    /// No replan this tick.
    pub const NONE: Self = Self {
        target_p_ned_m: [f64::NAN; 3],
        lead_time_s: f64::NAN,
        steps: f64::NAN,
        min_time: f64::NAN,
    };
}

/// One control tick of a traced run: the app's view next to the simulator's truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TraceRow {
    /// World / autopilot time, s.
    pub t_s: f64,
    /// FSM state (as a number: 0 Stand By, 1 Search, 2 Landing, 3 End, 4 Failsafe).
    pub state: u8,
    /// Vehicle position (truth), NED, m.
    pub p_ned_m: [f64; 3],
    /// Vehicle velocity (truth), NED, m/s.
    pub v_ned_mps: [f64; 3],
    /// Reference position tracked this tick, NED, m (NaN when none).
    pub ref_p_ned_m: [f64; 3],
    /// The app's platform estimate (NaN when none).
    pub est_platform: PlatformTrace,
    /// The platform's truth.
    pub true_platform: PlatformTrace,
    /// Vision measurements fused this tick.
    pub vision_fused: u8,
    /// Vehicle tilt (truth), deg.
    pub tilt_deg: f64,
    /// The replan of this tick.
    pub replan: ReplanTrace,
    /// The vehicle position the app flew on (its telemetry), NED, m (NaN when none).
    pub app_p_ned_m: [f64; 3],
    /// The vehicle velocity the app flew on (its telemetry), NED, m/s (NaN when none).
    pub app_v_ned_mps: [f64; 3],
    /// The app's deck height in the autopilot's frame, m (NaN when none).
    pub app_deck_height_m: f64,
    /// The deck's true height in the world frame, m.
    pub true_deck_height_m: f64,
    /// The controller's commanded acceleration (gravity excluded), NED, m/s² (NaN when none).
    pub a_cmd_ned_mps2: [f64; 3],
    /// The controller's drag estimate f̂, NED, m/s² (NaN when none).
    pub f_hat_ned_mps2: [f64; 3],
    /// The controller's sliding variable s, NED, m/s (NaN when none).
    pub s_ned_mps: [f64; 3],
    /// The commanded tilt of the thrust axis, deg (NaN when none).
    pub cmd_tilt_deg: f64,
    /// The commanded collective thrust, normalised (NaN when none).
    pub cmd_thrust_norm: f64,
    /// The wind model's mean speed at the UAV, m/s (NaN when none).
    pub wind_model_mps: f64,
}

impl TraceRow {
    /// CSV header matching [`TraceRow::csv`].
    pub const CSV_HEADER: &'static str = "t_s,state,n_m,e_m,d_m,vn_mps,ve_mps,vd_mps,ref_n_m,ref_e_m,ref_d_m,est_n_m,est_e_m,est_speed_mps,est_heading_rad,true_n_m,true_e_m,true_speed_mps,true_heading_rad,vision_fused,tilt_deg,tgt_n_m,tgt_e_m,tgt_d_m,lead_s,steps,min_time,app_n_m,app_e_m,app_d_m,app_deck_h_m,true_deck_h_m,app_vn_mps,app_ve_mps,app_vd_mps,acmd_n,acmd_e,acmd_d,fhat_n,fhat_e,fhat_d,s_n,s_e,s_d,cmd_tilt_deg,cmd_thrust,wind_model_mps";

    /// One CSV line (no newline).
    pub fn csv(&self) -> String {
        let mut v: Vec<String> = vec![format!("{:.3}", self.t_s), self.state.to_string()];
        let plat = |p: &PlatformTrace| [p.n_m, p.e_m, p.speed_mps, p.heading_rad];
        for x in self
            .p_ned_m
            .iter()
            .chain(&self.v_ned_mps)
            .chain(&self.ref_p_ned_m)
            .chain(&plat(&self.est_platform))
            .chain(&plat(&self.true_platform))
        {
            v.push(format!("{x:.4}"));
        }
        v.push(self.vision_fused.to_string());
        v.push(format!("{:.2}", self.tilt_deg));
        let r = &self.replan;
        for x in r
            .target_p_ned_m
            .iter()
            .chain(&[r.lead_time_s, r.steps, r.min_time])
            .chain(&self.app_p_ned_m)
            .chain(&[self.app_deck_height_m, self.true_deck_height_m])
            .chain(&self.app_v_ned_mps)
            .chain(&self.a_cmd_ned_mps2)
            .chain(&self.f_hat_ned_mps2)
            .chain(&self.s_ned_mps)
            .chain(&[self.cmd_tilt_deg, self.cmd_thrust_norm, self.wind_model_mps])
        {
            v.push(format!("{x:.4}"));
        }
        v.join(",")
    }
}

/// One vision measurement of a traced run against the truth at its exposure time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct VisionTraceRow {
    /// Exposure time, s.
    pub t_s: f64,
    /// Position error along the platform's heading, m.
    pub err_fwd_m: f64,
    /// Position error to the platform's right, m.
    pub err_right_m: f64,
    /// Heading error, rad (NaN without a heading).
    pub err_heading_rad: f64,
    /// The measurement's claimed 1-sigma position, m.
    pub sigma_pos_m: f64,
    /// Tags used.
    pub tags: usize,
}

impl VisionTraceRow {
    /// CSV header matching [`VisionTraceRow::csv`].
    pub const CSV_HEADER: &'static str =
        "t_s,err_fwd_m,err_right_m,err_heading_rad,sigma_pos_m,tags";

    /// One CSV line (no newline).
    pub fn csv(&self) -> String {
        [
            self.t_s,
            self.err_fwd_m,
            self.err_right_m,
            self.err_heading_rad,
            self.sigma_pos_m,
            self.tags as f64,
        ]
        .iter()
        .map(|x| format!("{x:.5}"))
        .collect::<Vec<_>>()
        .join(",")
    }
}

/// The result of one run (one JSON line of a campaign).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// Simulator seed.
    pub seed: u64,
    /// How the run ended.
    pub outcome: RunOutcome,
    /// Crash reason or hand-back reason.
    pub reason: Option<String>,
    /// Controller variant.
    pub controller: String,
    /// Landing strategy (`direct`, `hover-then-descend`).
    #[serde(default)]
    pub planner: String,
    /// Scenario name (empty in lines written before it was recorded).
    #[serde(default)]
    pub scenario: String,
    /// Fingerprint of everything that defines the campaign but the seed (the resolved params,
    /// scenario, controller and options; [`super::runner::RunOptions::config_id`]): shards
    /// merge only when it agrees (empty in lines written before it was recorded).
    #[serde(default)]
    pub config_id: String,
    /// Exposure time of the first accepted tag detection (world / autopilot time), s.
    pub first_detection_s: Option<f64>,
    /// Distance from the vehicle to P (base of the plate) at the first detection's exposure
    /// (truth; diagnostics: the landing clock starts there), m.
    #[serde(default)]
    pub first_detection_range_m: Option<f64>,
    /// Touchdown (world truth) minus the first detection, s; landed runs only.
    pub landing_time_s: Option<f64>,
    /// Touchdown time since the ground vehicle's maneuver began, s.
    pub since_maneuver_start_s: Option<f64>,
    /// Distance of the centre of mass from the deck centre at touchdown, m.
    pub touchdown_error_m: Option<f64>,
    /// Relative speed to the deck at touchdown, m/s.
    pub touchdown_rel_speed_mps: Option<f64>,
    /// Downward relative speed at touchdown, m/s.
    #[serde(default)]
    pub touchdown_down_speed_mps: Option<f64>,
    /// Tilt at touchdown, deg.
    #[serde(default)]
    pub touchdown_tilt_deg: Option<f64>,
    /// Largest distance between the vehicle (telemetry) and the tracked reference, m.
    pub max_tracking_error_m: f64,
    /// Replans the planner failed.
    pub solver_failures: u64,
    /// Replans accepted.
    pub replans: u64,
    /// Vision measurements delivered to the core.
    pub detections: u64,
    /// Camera frames taken (one per frame period; processed or skipped by the view gate).
    pub frames: u64,
    /// Frames the view gate skipped (`vision.gate_*`): not rendered in process (the networked
    /// simulator renders them and the app drops them unsearched).
    #[serde(default)]
    pub frames_out_of_view: u64,
    /// Ground-vehicle GPS fixes delivered to the core.
    pub gps_fixes: u64,
    /// Simulated time at the end of the run, s.
    pub sim_time_s: f64,
    /// Wall-clock time of the run, s (not deterministic).
    pub wall_s: f64,
    /// FNV-1a hash of every setpoint sent (time, quaternion, thrust): the determinism check.
    pub setpoint_hash: String,
    /// Setpoints sent.
    pub setpoints: u64,
    /// The simulated companion clock: autopilot seconds per local second, and the largest error
    /// of the node's estimated autopilot time at its control ticks once synced (2 s after boot),
    /// ms.
    #[serde(default)]
    pub clock_rate: Option<f64>,
    /// See `clock_rate`.
    #[serde(default)]
    pub clock_error_max_ms: Option<f64>,
    /// At End: the app's platform velocity estimate minus the truth (north, east), m/s.
    #[serde(default)]
    pub end_platform_velocity_error_mps: Option<[f64; 2]>,
    /// At End: the app's estimate of the relative speed to the platform, m/s.
    #[serde(default)]
    pub end_est_rel_speed_mps: Option<f64>,
    /// The wind table's online scale at the last setpoint (`None`: adaptation off).
    #[serde(default)]
    pub wind_scale: Option<f64>,
    /// At End: the true relative speed (vehicle minus deck velocity), m/s.
    #[serde(default)]
    pub end_true_rel_speed_mps: Option<f64>,
    /// At End: the vehicle's position relative to P (base of the plate) in the platform frame
    /// (x forward, y right, z down), truth, m.
    #[serde(default)]
    pub end_true_offset_plat_m: Option<[f64; 3]>,
    /// Frames in which a bundle tag was fully inside the image (simulator truth, diagnostics).
    #[serde(default)]
    pub tag_visible_frames: u64,
    /// What became of the frames in which a bundle tag was fully visible: vision outcome (and
    /// `low_margin` / `at_border` when detections were dropped) -> frames (diagnostics).
    #[serde(default)]
    pub visible_frame_outcomes: std::collections::BTreeMap<String, u64>,
    /// When the world decided the outcome: the vehicle's position relative to P in the platform
    /// frame (x forward, y right, z down) and its velocity relative to the platform in the same
    /// axes (truth, diagnostics), m and m/s.
    #[serde(default)]
    pub outcome_offset_plat_m: Option<[f64; 3]>,
    /// See `outcome_offset_plat_m`, m/s.
    #[serde(default)]
    pub outcome_rel_v_plat_mps: Option<[f64; 3]>,
    /// FSM transitions (`t s: from -> to: reason`).
    #[serde(default)]
    pub transitions: Vec<String>,
    /// Per-tick trace when the run was traced (not in the JSON line).
    #[serde(skip)]
    pub trace: Vec<TraceRow>,
    /// Traced runs: every vision measurement against the truth (not in the JSON line).
    #[serde(skip)]
    pub vision_trace: Vec<VisionTraceRow>,
}

impl RunResult {
    /// A run that could not be set up or stepped: outcome `error` with the message.
    pub fn error(seed: u64, controller: String, planner: String, message: String) -> Self {
        Self {
            seed,
            outcome: RunOutcome::Error,
            reason: Some(message),
            controller,
            planner,
            scenario: String::new(),
            config_id: String::new(),
            first_detection_s: None,
            first_detection_range_m: None,
            landing_time_s: None,
            since_maneuver_start_s: None,
            touchdown_error_m: None,
            touchdown_rel_speed_mps: None,
            touchdown_down_speed_mps: None,
            touchdown_tilt_deg: None,
            max_tracking_error_m: 0.0,
            solver_failures: 0,
            replans: 0,
            detections: 0,
            frames: 0,
            frames_out_of_view: 0,
            gps_fixes: 0,
            sim_time_s: 0.0,
            wall_s: 0.0,
            setpoint_hash: String::new(),
            setpoints: 0,
            clock_rate: None,
            clock_error_max_ms: None,
            end_platform_velocity_error_mps: None,
            end_est_rel_speed_mps: None,
            wind_scale: None,
            end_true_rel_speed_mps: None,
            end_true_offset_plat_m: None,
            tag_visible_frames: 0,
            visible_frame_outcomes: Default::default(),
            outcome_offset_plat_m: None,
            outcome_rel_v_plat_mps: None,
            transitions: vec![],
            trace: vec![],
            vision_trace: vec![],
        }
    }
}

/// FNV-1a, 64 bit: the setpoint hash of a run.
#[derive(Debug, Clone, Copy)]
pub struct SetpointHash(u64);

impl Default for SetpointHash {
    fn default() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
}

impl SetpointHash {
    /// Adds bytes.
    pub fn add(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 ^= u64::from(*b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }

    /// As 16 hex digits.
    pub fn hex(&self) -> String {
        format!("{:016x}", self.0)
    }
}
