//! The pure PX4 emulation: what PX4 SITL does on its MAVLink links, without sockets or a clock.
//!
//! [`Px4Emulator`] plays the autopilot (system 1, component 1 by default): it answers
//! COMMAND_LONG / COMMAND_INT with COMMAND_ACK under PX4's arming and mode-switch rules, follows
//! SET_ATTITUDE_TARGET (and SET_POSITION_TARGET_LOCAL_NED) in OFFBOARD, runs the offboard-loss
//! failsafe, flies hold / land / takeoff with its own position controller ([`control`]), replies
//! to TIMESYNC, and schedules the telemetry streams. [`RoverEmulator`] plays the ground vehicle.
//!
//! Time is an input everywhere: `now_s` is simulated seconds since boot (the same clock as
//! `time_boot_ms` and the camera's exposure times). The shell owns sockets and the clock, calls
//! [`Px4Emulator::handle`] for every received message, [`Px4Emulator::tick`] at the physics rate,
//! and reads back [`Px4Emulator::armed`] and [`Px4Emulator::attitude_command`] to drive the world.

pub mod control;
pub mod ekf;
pub mod mode;
pub mod params;
pub mod rover;
pub mod setpoint;

use std::collections::VecDeque;

use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavLandedState, MavMessage, MavModeFlag, MavResult, MavSeverity,
    MavState, MavSysStatusSensor, MavType, MavVtolState,
};
use mavlink::MavHeader;
use nalgebra::{UnitQuaternion, Vector3};
use thiserror::Error;

pub use control::{PositionControlParams, PositionController, PositionTarget};
pub use mode::{AutoSubMode, MainMode, Px4Mode};
pub use rover::{RoverConfig, RoverEmulator, RoverFix};
pub use setpoint::{decode_attitude_target, decode_position_target, OffboardSetpoint};

use control::yaw_of;

/// One outgoing message: the header (sender ids; the shell numbers the sequence) and the body.
pub type Outgoing = (MavHeader, MavMessage);

/// PX4's magic `param2` of MAV_CMD_COMPONENT_ARM_DISARM that forces arming / disarming.
pub const FORCE_ARM_DISARM_MAGIC: f32 = 21196.0;

/// A bad emulator configuration.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum Px4ConfigError {
    /// A value is out of its range or not finite.
    #[error("px4 emulator config: {name} = {value} is invalid ({why})")]
    Invalid {
        /// Which setting.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What is expected.
        why: &'static str,
    },
}

/// What PX4 does when the offboard setpoints stop (PX4's COM_OBL_RC_ACT, for a vehicle without
/// RC).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OffboardLossAction {
    /// Switch to AUTO.LOITER: hold the position where the loss happened.
    Hold,
    /// Switch to AUTO.LAND: descend where the loss happened and disarm on the ground.
    Land,
}

/// PX4's landed state as reported in EXTENDED_SYS_STATE.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LandedState {
    /// On the ground (or the deck).
    OnGround,
    /// Climbing out in AUTO.TAKEOFF.
    Takeoff,
    /// Flying.
    InAir,
    /// Descending in AUTO.LAND.
    Landing,
}

impl LandedState {
    /// The MAVLink enum value.
    pub fn to_mav(self) -> MavLandedState {
        match self {
            LandedState::OnGround => MavLandedState::MAV_LANDED_STATE_ON_GROUND,
            LandedState::Takeoff => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
            LandedState::InAir => MavLandedState::MAV_LANDED_STATE_IN_AIR,
            LandedState::Landing => MavLandedState::MAV_LANDED_STATE_LANDING,
        }
    }
}

/// Telemetry stream rates, Hz (0 disables a stream). MAV_CMD_SET_MESSAGE_INTERVAL changes them
/// at run time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamRates {
    /// HEARTBEAT.
    pub heartbeat_hz: f64,
    /// SYS_STATUS.
    pub sys_status_hz: f64,
    /// EXTENDED_SYS_STATE.
    pub extended_sys_state_hz: f64,
    /// LOCAL_POSITION_NED.
    pub local_position_ned_hz: f64,
    /// ATTITUDE_QUATERNION.
    pub attitude_quaternion_hz: f64,
    /// ATTITUDE (Euler angles).
    pub attitude_hz: f64,
    /// ATTITUDE_TARGET (the active attitude setpoint).
    pub attitude_target_hz: f64,
    /// GLOBAL_POSITION_INT of the quad (needs a geodetic position in the truth).
    pub global_position_int_hz: f64,
    /// HOME_POSITION (also sent whenever home changes).
    pub home_position_hz: f64,
}

/// PX4's defaults on an onboard-mode MAVLink link (the offboard port), as measured on PX4 SITL
/// v1.17 (SIH): LOCAL_POSITION_NED about 29 Hz (30 here), ATTITUDE about 145 Hz,
/// ATTITUDE_QUATERNION 50 Hz, HEARTBEAT 1 Hz, and EXTENDED_SYS_STATE not streamed unless
/// requested (MAV_CMD_SET_MESSAGE_INTERVAL).
impl Default for StreamRates {
    fn default() -> Self {
        Self {
            heartbeat_hz: 1.0,
            sys_status_hz: 1.0,
            extended_sys_state_hz: 0.0,
            local_position_ned_hz: 30.0,
            attitude_quaternion_hz: 50.0,
            attitude_hz: 145.0,
            attitude_target_hz: 25.0,
            global_position_int_hz: 10.0,
            home_position_hz: 0.5,
        }
    }
}

/// The emulator's settings (PX4 parameter names in brackets).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4Config {
    /// MAVLink system id of the autopilot (MAV_SYS_ID).
    pub system_id: u8,
    /// MAVLink component id of the autopilot.
    pub component_id: u8,
    /// Normalised collective thrust that hovers the vehicle: what the emulated position
    /// controller flies with (PX4's hover thrust estimator converged).
    pub hover_thrust_norm: f64,
    /// What the MPC_THR_HOVER parameter says (PARAM_VALUE), when it is not the vehicle's true
    /// hover thrust (an uncalibrated PX4: its default is 0.5); `None`: `hover_thrust_norm`.
    pub hover_param_norm: Option<f64>,
    /// Offboard setpoint timeout that triggers the failsafe, s (COM_OF_LOSS_T).
    pub offboard_loss_timeout_s: f64,
    /// The failsafe action (COM_OBL_RC_ACT).
    pub offboard_loss_action: OffboardLossAction,
    /// Largest gap between setpoints for the stream to count as continuous, s (PX4 wants >= 2 Hz).
    pub offboard_max_gap_s: f64,
    /// How long the stream must have been continuous before OFFBOARD can be armed or entered in
    /// flight, s.
    pub offboard_available_after_s: f64,
    /// Descent speed of AUTO.LAND, m/s (MPC_LAND_SPEED).
    pub land_speed_mps: f64,
    /// Takeoff altitude above home, m (MIS_TAKEOFF_ALT).
    pub takeoff_alt_m: f64,
    /// Takeoff climb speed, m/s (MPC_TKO_SPEED).
    pub takeoff_speed_mps: f64,
    /// Hysteresis of each land-detector stage (ground contact, maybe landed, landed), s
    /// (PX4: about 0.3 s each).
    pub land_detect_s: f64,
    /// Largest |vz| of the estimate for ground contact, m/s (LNDMC_Z_VEL_MAX).
    pub land_z_vel_max_mps: f64,
    /// Largest horizontal speed of the estimate (local NED) for "landed", m/s
    /// (LNDMC_XY_VEL_MAX): on a deck moving faster, PX4 never says landed.
    pub land_xy_vel_max_mps: f64,
    /// Minimum collective thrust (MPC_THR_MIN); "low thrust" for the land detector is below
    /// `min + 0.3 (hover - min)`.
    pub thrust_min_norm: f64,
    /// Auto-disarm after landing, s; 0 disables (COM_DISARM_LAND). AUTO.LAND disarms at once.
    pub disarm_land_s: f64,
    /// Auto-disarm when armed on the ground without taking off, s; 0 disables (COM_DISARM_PRFLT).
    pub disarm_preflight_s: f64,
    /// The mode after boot.
    pub initial_mode: Px4Mode,
    /// Boot time before the pre-arm checks pass, s: until then HEARTBEAT says UNINIT, SYS_STATUS
    /// reports the pre-arm check failing and arming is TEMPORARILY_REJECTED (PX4 SIH here: about
    /// 3-5 s after start; 0: ready at once).
    pub ready_after_s: f64,
    /// Telemetry rates.
    pub rates: StreamRates,
    /// Position controller gains and limits.
    pub position_control: PositionControlParams,
}

impl Default for Px4Config {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: 1,
            hover_thrust_norm: 0.5,
            hover_param_norm: None,
            offboard_loss_timeout_s: 1.0,
            offboard_loss_action: OffboardLossAction::Hold,
            offboard_max_gap_s: 0.5,
            offboard_available_after_s: 1.0,
            land_speed_mps: 0.7,
            takeoff_alt_m: 2.5,
            takeoff_speed_mps: 1.5,
            land_detect_s: 0.3,
            land_z_vel_max_mps: 0.5,
            land_xy_vel_max_mps: 1.5,
            thrust_min_norm: 0.12,
            disarm_land_s: 2.0,
            disarm_preflight_s: 10.0,
            initial_mode: Px4Mode::AutoLoiter,
            ready_after_s: 0.0,
            rates: StreamRates::default(),
            position_control: PositionControlParams::default(),
        }
    }
}

impl Px4Config {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), Px4ConfigError> {
        let check = |name: &'static str, value: f64, ok: bool, why: &'static str| {
            if ok && value.is_finite() {
                Ok(())
            } else {
                Err(Px4ConfigError::Invalid { name, value, why })
            }
        };
        let h = self.hover_thrust_norm;
        check("hover_thrust_norm", h, h > 0.0 && h < 1.0, "in (0, 1)")?;
        let v = self.offboard_loss_timeout_s;
        check("offboard_loss_timeout_s", v, v > 0.0, "> 0")?;
        let v = self.ready_after_s;
        check("ready_after_s", v, v >= 0.0, ">= 0")?;
        let v = self.offboard_max_gap_s;
        check("offboard_max_gap_s", v, v > 0.0, "> 0")?;
        let v = self.offboard_available_after_s;
        check("offboard_available_after_s", v, v >= 0.0, ">= 0")?;
        let v = self.land_speed_mps;
        check("land_speed_mps", v, v > 0.0, "> 0")?;
        let v = self.takeoff_alt_m;
        check("takeoff_alt_m", v, v > 0.0, "> 0")?;
        let v = self.takeoff_speed_mps;
        check("takeoff_speed_mps", v, v > 0.0, "> 0")?;
        let v = self.land_detect_s;
        check("land_detect_s", v, v >= 0.0, ">= 0")?;
        let v = self.land_z_vel_max_mps;
        check("land_z_vel_max_mps", v, v > 0.0, "> 0")?;
        let v = self.land_xy_vel_max_mps;
        check("land_xy_vel_max_mps", v, v > 0.0, "> 0")?;
        let v = self.thrust_min_norm;
        check(
            "thrust_min_norm",
            v,
            (0.0..h).contains(&v),
            "in [0, hover_thrust_norm)",
        )?;
        let v = self.disarm_land_s;
        check("disarm_land_s", v, v >= 0.0, ">= 0")?;
        let v = self.disarm_preflight_s;
        check("disarm_preflight_s", v, v >= 0.0, ">= 0")?;
        let r = &self.rates;
        for (name, v) in [
            ("rates.heartbeat_hz", r.heartbeat_hz),
            ("rates.sys_status_hz", r.sys_status_hz),
            ("rates.extended_sys_state_hz", r.extended_sys_state_hz),
            ("rates.local_position_ned_hz", r.local_position_ned_hz),
            ("rates.attitude_quaternion_hz", r.attitude_quaternion_hz),
            ("rates.attitude_hz", r.attitude_hz),
            ("rates.attitude_target_hz", r.attitude_target_hz),
            ("rates.global_position_int_hz", r.global_position_int_hz),
            ("rates.home_position_hz", r.home_position_hz),
        ] {
            check(name, v, (0.0..=1000.0).contains(&v), "0..=1000 Hz")?;
        }
        Ok(())
    }
}

/// A geodetic position (WGS-84 degrees, metres above mean sea level).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GlobalPosition {
    /// Latitude, degrees.
    pub lat_deg: f64,
    /// Longitude, degrees.
    pub lon_deg: f64,
    /// Altitude AMSL, m.
    pub alt_m: f64,
}

/// The vehicle's state as the emulated estimator reports it: the truth, or the truth with
/// [`ekf::EkfErrors`] applied by the shell.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleTruth {
    /// Position, local NED m.
    pub p_ned_m: Vector3<f64>,
    /// Velocity, NED m/s.
    pub v_ned_mps: Vector3<f64>,
    /// Attitude, body FRD -> NED.
    pub q_ned_frd: UnitQuaternion<f64>,
    /// Body rates, FRD rad/s.
    pub omega_frd_radps: Vector3<f64>,
    /// Whether the vehicle touches the ground or the deck.
    pub in_contact: bool,
    /// Geodetic position, when the shell knows the local frame's origin.
    pub global: Option<GlobalPosition>,
    /// The battery (SYS_STATUS); `None`: a full 4S pack at 16.2 V, current unknown.
    pub battery: Option<crate::battery::BatteryReading>,
}

impl VehicleTruth {
    /// At rest, level, at a point.
    pub fn at_rest(p_ned_m: Vector3<f64>, in_contact: bool) -> Self {
        Self {
            p_ned_m,
            v_ned_mps: Vector3::zeros(),
            q_ned_frd: UnitQuaternion::identity(),
            omega_frd_radps: Vector3::zeros(),
            in_contact,
            global: None,
            battery: None,
        }
    }
}

/// The attitude loop's input: what the autopilot asks the vehicle's attitude controller to track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeCommand {
    /// Target attitude, body FRD -> NED (MAVLink's q).
    pub q_ned_frd: UnitQuaternion<f64>,
    /// Normalised collective thrust, 0..1.
    pub thrust_norm: f64,
    /// Body-rate setpoint, FRD rad/s; when present the attitude is not tracked.
    pub body_rates_frd_radps: Option<Vector3<f64>>,
    /// Yaw-rate feed-forward, rad/s.
    pub yaw_rate_ff_radps: Option<f64>,
}

impl AttitudeCommand {
    /// Level at a yaw with a thrust.
    pub fn level(yaw_rad: f64, thrust_norm: f64) -> Self {
        Self {
            q_ned_frd: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad),
            thrust_norm,
            body_rates_frd_radps: None,
            yaw_rate_ff_radps: None,
        }
    }
}

/// Why the emulator changed mode or arming on its own (reported by [`Px4Emulator::take_events`]
/// for logs; the link sees the same as STATUSTEXT and HEARTBEAT).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Px4Event {
    /// Armed by a command.
    Armed {
        /// Time, s.
        t_s: f64,
    },
    /// Disarmed (by a command, a landing or the preflight timeout).
    Disarmed {
        /// Time, s.
        t_s: f64,
    },
    /// The mode changed.
    ModeChanged {
        /// Time, s.
        t_s: f64,
        /// The new mode.
        mode: Px4Mode,
    },
    /// The offboard-loss failsafe fired.
    OffboardLost {
        /// Time, s.
        t_s: f64,
        /// Where it went.
        to: Px4Mode,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Home {
    p_ned_m: Vector3<f64>,
    global: Option<GlobalPosition>,
    yaw_rad: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct StreamClock {
    next_s: f64,
}

/// The telemetry streams, in the order they are emitted within one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stream {
    Heartbeat,
    SysStatus,
    ExtendedSysState,
    LocalPositionNed,
    AttitudeQuaternion,
    Attitude,
    AttitudeTarget,
    GlobalPositionInt,
    HomePosition,
}

const STREAMS: [Stream; 9] = [
    Stream::Heartbeat,
    Stream::SysStatus,
    Stream::ExtendedSysState,
    Stream::LocalPositionNed,
    Stream::AttitudeQuaternion,
    Stream::Attitude,
    Stream::AttitudeTarget,
    Stream::GlobalPositionInt,
    Stream::HomePosition,
];

impl Stream {
    fn message_id(self) -> u32 {
        match self {
            Stream::Heartbeat => 0,
            Stream::SysStatus => 1,
            Stream::ExtendedSysState => 245,
            Stream::LocalPositionNed => 32,
            Stream::AttitudeQuaternion => 31,
            Stream::Attitude => 30,
            Stream::AttitudeTarget => 83,
            Stream::GlobalPositionInt => 33,
            Stream::HomePosition => 242,
        }
    }

    fn from_message_id(id: u32) -> Option<Stream> {
        STREAMS.iter().copied().find(|s| s.message_id() == id)
    }

    fn rate(self, r: &mut StreamRates) -> &mut f64 {
        match self {
            Stream::Heartbeat => &mut r.heartbeat_hz,
            Stream::SysStatus => &mut r.sys_status_hz,
            Stream::ExtendedSysState => &mut r.extended_sys_state_hz,
            Stream::LocalPositionNed => &mut r.local_position_ned_hz,
            Stream::AttitudeQuaternion => &mut r.attitude_quaternion_hz,
            Stream::Attitude => &mut r.attitude_hz,
            Stream::AttitudeTarget => &mut r.attitude_target_hz,
            Stream::GlobalPositionInt => &mut r.global_position_int_hz,
            Stream::HomePosition => &mut r.home_position_hz,
        }
    }
}

/// The PX4 autopilot emulator. See the module docs.
#[derive(Debug, Clone)]
pub struct Px4Emulator {
    cfg: Px4Config,
    rates: StreamRates,
    clocks: [StreamClock; 9],
    armed: bool,
    armed_at_s: f64,
    flown_since_arm: bool,
    mode: Px4Mode,
    landed: LandedState,
    on_ground: bool,
    contact_since_s: Option<f64>,
    maybe_landed_since_s: Option<f64>,
    landed_raw_since_s: Option<f64>,
    airborne_since_s: Option<f64>,
    landed_since_s: Option<f64>,
    // Offboard stream bookkeeping.
    last_setpoint_s: Option<f64>,
    stream_start_s: Option<f64>,
    offboard_sp: Option<OffboardSetpoint>,
    // Autopilot-flown modes.
    auto_target: Option<PositionTarget>,
    pos_ctl: PositionController,
    command: AttitudeCommand,
    home: Option<Home>,
    home_dirty: bool,
    last_truth: Option<VehicleTruth>,
    last_now_s: f64,
    pending: VecDeque<Outgoing>,
    events: Vec<Px4Event>,
}

impl Px4Emulator {
    /// A freshly booted autopilot, disarmed, in `cfg.initial_mode`.
    pub fn new(cfg: &Px4Config) -> Result<Self, Px4ConfigError> {
        cfg.validate()?;
        Ok(Self {
            cfg: *cfg,
            rates: cfg.rates,
            clocks: [StreamClock { next_s: 0.0 }; 9],
            armed: false,
            armed_at_s: 0.0,
            flown_since_arm: false,
            mode: cfg.initial_mode,
            landed: LandedState::OnGround,
            on_ground: true,
            contact_since_s: None,
            maybe_landed_since_s: None,
            landed_raw_since_s: None,
            airborne_since_s: None,
            landed_since_s: Some(0.0),
            last_setpoint_s: None,
            stream_start_s: None,
            offboard_sp: None,
            auto_target: None,
            pos_ctl: PositionController::new(cfg.position_control, cfg.hover_thrust_norm),
            command: AttitudeCommand::level(0.0, 0.0),
            home: None,
            home_dirty: false,
            last_truth: None,
            last_now_s: 0.0,
            pending: VecDeque::new(),
            events: Vec::new(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &Px4Config {
        &self.cfg
    }

    /// Whether the motors are armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// The current flight mode.
    pub fn mode(&self) -> Px4Mode {
        self.mode
    }

    /// The landed state (EXTENDED_SYS_STATE).
    pub fn landed_state(&self) -> LandedState {
        self.landed
    }

    /// The setpoint the attitude loop must track now (the last offboard attitude setpoint in
    /// OFFBOARD, the position controller's output in the autopilot-flown modes).
    pub fn attitude_command(&self) -> AttitudeCommand {
        self.command
    }

    /// The current telemetry rates.
    pub fn rates(&self) -> StreamRates {
        self.rates
    }

    /// Whether the offboard stream is live now (a setpoint within COM_OF_LOSS_T).
    pub fn offboard_stream_live(&self, now_s: f64) -> bool {
        self.last_setpoint_s
            .is_some_and(|t| now_s - t <= self.cfg.offboard_loss_timeout_s)
    }

    /// Whether OFFBOARD may be armed or entered in flight now: the stream is live and has been
    /// continuous (gaps below `offboard_max_gap_s`) for `offboard_available_after_s`.
    pub fn offboard_available(&self, now_s: f64) -> bool {
        match (self.last_setpoint_s, self.stream_start_s) {
            (Some(last), Some(start)) => {
                now_s - last <= self.cfg.offboard_max_gap_s
                    && now_s - start >= self.cfg.offboard_available_after_s
            }
            _ => false,
        }
    }

    /// Drains the events since the last call.
    pub fn take_events(&mut self) -> Vec<Px4Event> {
        std::mem::take(&mut self.events)
    }

    /// HEARTBEAT `custom_mode` now.
    pub fn custom_mode(&self) -> u32 {
        self.mode.custom_mode()
    }

    fn header(&self) -> MavHeader {
        MavHeader {
            system_id: u32::from(self.cfg.system_id),
            component_id: self.cfg.component_id,
            sequence: 0,
        }
    }

    fn addressed_to_us(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == 0 || target_system == self.cfg.system_id)
            && (target_component == 0 || target_component == self.cfg.component_id)
    }

    /// Handles one received message at time `now_s`; returns the direct replies (COMMAND_ACK,
    /// TIMESYNC, requested messages) for the link it came on. Effects (arming, mode, setpoint)
    /// are visible through the accessors at once.
    // SET_MODE is deprecated in MAVLink but still sent by tools and still handled by PX4.
    #[allow(deprecated)]
    pub fn handle(&mut self, now_s: f64, from: &MavHeader, msg: &MavMessage) -> Vec<Outgoing> {
        self.last_now_s = now_s;
        let mut out = Vec::new();
        match msg {
            MavMessage::COMMAND_LONG(c)
                if self.addressed_to_us(c.target_system, c.target_component) =>
            {
                let params = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                let result = self.command(now_s, c.command, &params, &mut out);
                out.push(self.ack(from, c.command, result));
            }
            MavMessage::COMMAND_INT(c)
                if self.addressed_to_us(c.target_system, c.target_component) =>
            {
                let params = [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ];
                let result = self.command(now_s, c.command, &params, &mut out);
                out.push(self.ack(from, c.command, result));
            }
            MavMessage::SET_ATTITUDE_TARGET(s)
                if self.addressed_to_us(s.target_system, s.target_component) =>
            {
                let prev = match self.offboard_sp {
                    Some(OffboardSetpoint::Attitude(a)) => Some(a),
                    _ => None,
                };
                if let Some(sp) = decode_attitude_target(s, prev.as_ref()) {
                    self.note_setpoint(now_s, OffboardSetpoint::Attitude(sp));
                }
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s)
                if self.addressed_to_us(s.target_system, s.target_component) =>
            {
                if let Some(sp) = decode_position_target(s) {
                    self.note_setpoint(now_s, sp);
                }
            }
            MavMessage::SET_MODE(m) if m.target_system == self.cfg.system_id => {
                // PX4 turns SET_MODE into DO_SET_MODE and acks it as that command.
                let result = if m
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
                {
                    match Px4Mode::from_custom_mode(m.custom_mode) {
                        Some(mode) => self.try_set_mode(now_s, mode),
                        None => MavResult::MAV_RESULT_DENIED,
                    }
                } else {
                    MavResult::MAV_RESULT_DENIED
                };
                out.push(self.ack(from, MavCmd::MAV_CMD_DO_SET_MODE, result));
            }
            MavMessage::PARAM_REQUEST_LIST(r)
                if self.addressed_to_us(r.target_system, r.target_component) =>
            {
                for i in 0..params::PARAMS.len() {
                    if let Some(v) = params::value_message(&self.cfg, i) {
                        out.push((self.header(), MavMessage::PARAM_VALUE(v)));
                    }
                }
            }
            MavMessage::PARAM_REQUEST_READ(r)
                if self.addressed_to_us(r.target_system, r.target_component) =>
            {
                let index = usize::try_from(r.param_index)
                    .ok()
                    .or_else(|| params::index_of(r.param_id.to_str().unwrap_or_default()));
                if let Some(v) = index.and_then(|i| params::value_message(&self.cfg, i)) {
                    out.push((self.header(), MavMessage::PARAM_VALUE(v)));
                }
            }
            MavMessage::PARAM_SET(p)
                if self.addressed_to_us(p.target_system, p.target_component) =>
            {
                if let Some(i) = params::index_of(p.param_id.to_str().unwrap_or_default()) {
                    let value = params::decode_value(p.param_type, p.param_value);
                    if params::set(&mut self.cfg, i, value) {
                        self.pos_ctl.set_hover_thrust(self.cfg.hover_thrust_norm);
                    }
                    // The current value either way, as PX4 answers.
                    if let Some(v) = params::value_message(&self.cfg, i) {
                        out.push((self.header(), MavMessage::PARAM_VALUE(v)));
                    }
                }
            }
            MavMessage::TIMESYNC(t) if t.tc1 == 0 => {
                out.push((
                    self.header(),
                    MavMessage::TIMESYNC(mavlink::dialects::common::TIMESYNC_DATA {
                        tc1: time_ns(now_s),
                        ts1: t.ts1,
                        target_system: u8::try_from(from.system_id).unwrap_or(0),
                        target_component: from.component_id,
                    }),
                ));
            }
            _ => {}
        }
        out
    }

    fn note_setpoint(&mut self, now_s: f64, sp: OffboardSetpoint) {
        let continuous = self
            .last_setpoint_s
            .is_some_and(|t| now_s - t <= self.cfg.offboard_max_gap_s);
        if !continuous {
            self.stream_start_s = Some(now_s);
        }
        self.last_setpoint_s = Some(now_s);
        let kind_changed = !matches!(
            (&self.offboard_sp, &sp),
            (
                Some(OffboardSetpoint::Attitude(_)),
                OffboardSetpoint::Attitude(_)
            ) | (
                Some(OffboardSetpoint::Position { .. }),
                OffboardSetpoint::Position { .. }
            )
        );
        if kind_changed {
            self.pos_ctl.reset();
        }
        self.offboard_sp = Some(sp);
        if self.mode == Px4Mode::Offboard {
            if let OffboardSetpoint::Attitude(a) = sp {
                self.command = a;
            }
        }
    }

    fn ack(&self, to: &MavHeader, command: MavCmd, result: MavResult) -> Outgoing {
        (
            self.header(),
            MavMessage::COMMAND_ACK(mavlink::dialects::common::COMMAND_ACK_DATA {
                command,
                result,
                progress: 0,
                result_param2: 0,
                target_system: u8::try_from(to.system_id).unwrap_or(0),
                target_component: to.component_id,
            }),
        )
    }

    fn statustext(&mut self, severity: MavSeverity, text: &str) {
        let msg = statustext(severity, text);
        self.pending.push_back((self.header(), msg));
    }

    fn command(
        &mut self,
        now_s: f64,
        cmd: MavCmd,
        p: &[f32; 7],
        out: &mut Vec<Outgoing>,
    ) -> MavResult {
        match cmd {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                let force = (p[1] - FORCE_ARM_DISARM_MAGIC).abs() < 0.5;
                if p[0] > 0.5 {
                    self.try_arm(now_s, force)
                } else {
                    self.try_disarm(now_s, force)
                }
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let custom =
                    (p[0].round() as i64) & i64::from(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) != 0;
                if !custom {
                    return MavResult::MAV_RESULT_DENIED;
                }
                match Px4Mode::from_command_params(p[1], p[2]) {
                    Some(m) => self.try_set_mode(now_s, m),
                    None => MavResult::MAV_RESULT_DENIED,
                }
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => {
                if !self.armed {
                    return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                }
                self.try_set_mode(now_s, Px4Mode::AutoTakeoff)
            }
            MavCmd::MAV_CMD_NAV_LAND => self.try_set_mode(now_s, Px4Mode::AutoLand),
            MavCmd::MAV_CMD_NAV_LOITER_UNLIM => self.try_set_mode(now_s, Px4Mode::AutoLoiter),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = p[0].round();
                let Some(stream) = (id >= 0.0)
                    .then(|| Stream::from_message_id(id as u32))
                    .flatten()
                else {
                    return MavResult::MAV_RESULT_DENIED;
                };
                let interval_us = p[1];
                let default = *stream.rate(&mut self.cfg.rates.clone());
                let hz = if interval_us < -0.5 {
                    0.0
                } else if interval_us.abs() < 0.5 {
                    default
                } else {
                    (1e6 / f64::from(interval_us)).min(1000.0)
                };
                *stream.rate(&mut self.rates) = hz;
                self.clocks[stream_index(stream)].next_s = now_s;
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => {
                let id = p[0].round();
                if id < 0.0 {
                    return MavResult::MAV_RESULT_DENIED;
                }
                let id = id as u32;
                if id == 148 {
                    out.push(self.autopilot_version());
                    return MavResult::MAV_RESULT_ACCEPTED;
                }
                let Some(stream) = Stream::from_message_id(id) else {
                    return MavResult::MAV_RESULT_DENIED;
                };
                match self.last_truth {
                    Some(truth) => match self.stream_message(now_s, stream, &truth) {
                        Some(m) => {
                            out.push(m);
                            MavResult::MAV_RESULT_ACCEPTED
                        }
                        None => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                    },
                    None => MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                }
            }
            #[allow(deprecated)]
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                out.push(self.autopilot_version());
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    fn try_arm(&mut self, now_s: f64, force: bool) -> MavResult {
        if self.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !force && !self.ready(now_s) {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Arming denied: Resolve system health failures first",
            );
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        if !force {
            if self.mode == Px4Mode::Offboard && !self.offboard_available(now_s) {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Arming denied: offboard signal lost or not yet available",
                );
                return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
            }
            if !self.mode.is_emulated() || self.mode == Px4Mode::AutoLand {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Arming denied: mode not armable",
                );
                return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
            }
        }
        self.armed = true;
        self.armed_at_s = now_s;
        if let (Px4Mode::Offboard, Some(OffboardSetpoint::Attitude(a))) =
            (self.mode, self.offboard_sp)
        {
            self.command = a;
        }
        self.flown_since_arm = !self.on_ground;
        self.pos_ctl.reset();
        self.auto_target = None;
        if self.on_ground {
            if let Some(t) = self.last_truth {
                self.set_home(&t);
            }
        }
        self.events.push(Px4Event::Armed { t_s: now_s });
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Armed by external command");
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn try_disarm(&mut self, now_s: f64, force: bool) -> MavResult {
        if !self.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !force && !self.on_ground {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Disarming denied: not landed",
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        self.disarm(now_s, "Disarmed by external command");
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn disarm(&mut self, now_s: f64, why: &str) {
        self.armed = false;
        self.command = AttitudeCommand {
            thrust_norm: 0.0,
            ..self.command
        };
        self.events.push(Px4Event::Disarmed { t_s: now_s });
        self.statustext(MavSeverity::MAV_SEVERITY_INFO, why);
    }

    fn try_set_mode(&mut self, now_s: f64, m: Px4Mode) -> MavResult {
        if !m.is_emulated() {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                &format!("Switching to {} is not supported by dynland-sitl", m.name()),
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        if m == self.mode {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if m == Px4Mode::Offboard && self.armed && !self.offboard_available(now_s) {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Switching to Offboard is currently not available",
            );
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        if m == Px4Mode::AutoTakeoff && !self.armed {
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        self.set_mode(now_s, m);
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn set_mode(&mut self, now_s: f64, m: Px4Mode) {
        self.mode = m;
        self.auto_target = None;
        self.pos_ctl.reset();
        if m == Px4Mode::Offboard {
            if let Some(OffboardSetpoint::Attitude(a)) = self.offboard_sp {
                self.command = a;
            }
        }
        self.events.push(Px4Event::ModeChanged {
            t_s: now_s,
            mode: m,
        });
    }

    fn set_home(&mut self, t: &VehicleTruth) {
        self.home = Some(Home {
            p_ned_m: t.p_ned_m,
            global: t.global,
            yaw_rad: yaw_of(&t.q_ned_frd),
        });
        self.home_dirty = true;
    }

    /// Advances the emulator to `now_s` with the vehicle's truth: land detector, failsafes,
    /// auto-disarm, the autopilot-flown modes' controller, and the telemetry that is due (plus
    /// queued STATUSTEXT), for every link.
    pub fn tick(&mut self, now_s: f64, truth: &VehicleTruth) -> Vec<Outgoing> {
        self.last_now_s = now_s;
        self.last_truth = Some(*truth);
        if self.home.is_none() {
            self.set_home(truth);
        }
        self.update_land_detector(now_s, truth);
        self.check_failsafes(now_s, truth);
        self.update_control(now_s, truth);

        let mut out: Vec<Outgoing> = self.pending.drain(..).collect();
        if self.home_dirty {
            self.home_dirty = false;
            if let Some(m) = self.stream_message(now_s, Stream::HomePosition, truth) {
                out.push(m);
            }
        }
        for (i, s) in STREAMS.iter().copied().enumerate() {
            let hz = *s.rate(&mut self.rates);
            if hz <= 0.0 {
                continue;
            }
            let period = 1.0 / hz;
            if now_s + 1e-9 >= self.clocks[i].next_s {
                let next = self.clocks[i].next_s + period;
                self.clocks[i].next_s = if next <= now_s { now_s + period } else { next };
                if let Some(m) = self.stream_message(now_s, s, truth) {
                    out.push(m);
                }
            }
        }
        out
    }

    /// PX4's multicopter land detector (LNDMC_*), from the estimate and the thrust it commands,
    /// never from the world's contact flag: ground contact = low thrust (or a blocked descent
    /// in AUTO.LAND) and |vz| < LNDMC_Z_VEL_MAX; maybe landed = ground contact and horizontal
    /// speed < LNDMC_XY_VEL_MAX; landed = maybe landed; each stage held for `land_detect_s`.
    /// Disarmed is landed. Takeoff: no ground contact for 0.1 s while armed.
    fn update_land_detector(&mut self, now_s: f64, est: &VehicleTruth) {
        let c = &self.cfg;
        let h = c.land_detect_s;
        let low_thrust = self.command.thrust_norm
            <= c.thrust_min_norm + 0.3 * (c.hover_thrust_norm - c.thrust_min_norm);
        let vz = est.v_ned_mps.z.abs();
        let blocked_descent =
            self.mode == Px4Mode::AutoLand && vz < 0.3 * c.land_speed_mps.max(0.1);
        let contact_raw = (low_thrust || blocked_descent) && vz < c.land_z_vel_max_mps;
        let slow_xy = est.v_ned_mps.xy().norm() < c.land_xy_vel_max_mps;
        let held = |since: &mut Option<f64>, cond: bool| -> bool {
            if cond {
                now_s - *since.get_or_insert(now_s) >= h - 1e-9
            } else {
                *since = None;
                false
            }
        };
        let ground_contact = held(&mut self.contact_since_s, contact_raw);
        let maybe_landed = held(&mut self.maybe_landed_since_s, ground_contact && slow_xy);
        let landed = !self.armed || held(&mut self.landed_raw_since_s, maybe_landed);
        if landed {
            self.airborne_since_s = None;
            if !self.on_ground {
                self.on_ground = true;
                self.landed_since_s = Some(now_s);
                if self.armed {
                    self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Landing detected");
                }
            }
        } else if contact_raw {
            self.airborne_since_s = None;
        } else {
            let since = *self.airborne_since_s.get_or_insert(now_s);
            if self.on_ground && now_s - since >= 0.1 {
                self.on_ground = false;
                self.landed_since_s = None;
                self.flown_since_arm = true;
                self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Takeoff detected");
            }
        }
        self.landed = if self.on_ground {
            LandedState::OnGround
        } else {
            match self.mode {
                Px4Mode::AutoLand => LandedState::Landing,
                Px4Mode::AutoTakeoff => LandedState::Takeoff,
                _ => LandedState::InAir,
            }
        };
    }

    fn check_failsafes(&mut self, now_s: f64, _truth: &VehicleTruth) {
        if !self.armed {
            return;
        }
        if self.mode == Px4Mode::Offboard && !self.offboard_stream_live(now_s) {
            let to = match self.cfg.offboard_loss_action {
                OffboardLossAction::Hold => Px4Mode::AutoLoiter,
                OffboardLossAction::Land => Px4Mode::AutoLand,
            };
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!(
                    "Failsafe activated: offboard control lost, switching to {}",
                    to.name()
                ),
            );
            self.set_mode(now_s, to);
            self.events.push(Px4Event::OffboardLost { t_s: now_s, to });
        }
        if self.on_ground {
            let landed_for = self.landed_since_s.map_or(0.0, |t| now_s - t);
            if self.mode == Px4Mode::AutoLand && self.flown_since_arm {
                self.disarm(now_s, "Disarmed by landing");
            } else if self.flown_since_arm
                && self.cfg.disarm_land_s > 0.0
                && landed_for >= self.cfg.disarm_land_s
            {
                self.disarm(now_s, "Disarmed by auto disarm on land");
            } else if !self.flown_since_arm
                && self.cfg.disarm_preflight_s > 0.0
                && now_s - self.armed_at_s >= self.cfg.disarm_preflight_s
            {
                self.disarm(now_s, "Disarmed by auto preflight disarming");
            }
        }
    }

    fn update_control(&mut self, now_s: f64, truth: &VehicleTruth) {
        if !self.armed {
            // The world ignores the setpoint while disarmed; ATTITUDE_TARGET still shows the
            // offboard setpoint, as PX4 does.
            self.command = match (self.mode, self.offboard_sp) {
                (Px4Mode::Offboard, Some(OffboardSetpoint::Attitude(a))) => a,
                _ => AttitudeCommand {
                    thrust_norm: 0.0,
                    ..self.command
                },
            };
            return;
        }
        let yaw = yaw_of(&truth.q_ned_frd);
        match self.mode {
            Px4Mode::Offboard => match self.offboard_sp {
                Some(OffboardSetpoint::Attitude(a)) => self.command = a,
                Some(OffboardSetpoint::Position {
                    p_ned_m,
                    v_ned_mps,
                    yaw_rad,
                }) => {
                    let target = PositionTarget {
                        p_ne_m: p_ned_m.map(|p| nalgebra::Vector2::new(p.x, p.y)),
                        p_d_m: p_ned_m.map(|p| p.z),
                        v_ff_ned_mps: v_ned_mps.unwrap_or_else(Vector3::zeros),
                        yaw_rad: yaw_rad.unwrap_or(yaw),
                        vel_max_up_mps: None,
                    };
                    self.command = self.pos_ctl.update(now_s, &target, truth);
                }
                None => self.command = AttitudeCommand::level(yaw, 0.0),
            },
            Px4Mode::AutoLoiter | Px4Mode::Posctl => {
                if self.on_ground
                    && self
                        .auto_target
                        .is_none_or(|t| t.p_d_m.is_some_and(|d| d >= truth.p_ned_m.z - 0.05))
                {
                    // Landed in hold: idle on the ground, as PX4 does.
                    self.auto_target = Some(PositionTarget::hold(&truth.p_ned_m, yaw));
                    self.pos_ctl.reset();
                    self.command = AttitudeCommand::level(yaw, 0.0);
                    return;
                }
                let brake = self.pos_ctl.params().acc_max_xy_mps2;
                let target = *self.auto_target.get_or_insert_with(|| {
                    let stop = control::stopping_point(&truth.p_ned_m, &truth.v_ned_mps, brake);
                    PositionTarget::hold(&stop, yaw)
                });
                self.command = self.pos_ctl.update(now_s, &target, truth);
            }
            Px4Mode::AutoLand => {
                if self.on_ground {
                    self.command = AttitudeCommand::level(yaw, 0.0);
                    return;
                }
                let land_speed = self.cfg.land_speed_mps;
                let target = *self.auto_target.get_or_insert_with(|| PositionTarget {
                    p_ne_m: Some(nalgebra::Vector2::new(truth.p_ned_m.x, truth.p_ned_m.y)),
                    p_d_m: None,
                    v_ff_ned_mps: Vector3::new(0.0, 0.0, land_speed),
                    yaw_rad: yaw,
                    vel_max_up_mps: None,
                });
                self.command = self.pos_ctl.update(now_s, &target, truth);
            }
            Px4Mode::AutoTakeoff => {
                let home_d = self.home.map_or(truth.p_ned_m.z, |h| h.p_ned_m.z);
                let alt = self.cfg.takeoff_alt_m;
                let speed = self.cfg.takeoff_speed_mps;
                let target = *self.auto_target.get_or_insert_with(|| PositionTarget {
                    p_ne_m: Some(nalgebra::Vector2::new(truth.p_ned_m.x, truth.p_ned_m.y)),
                    p_d_m: Some(home_d - alt),
                    v_ff_ned_mps: Vector3::zeros(),
                    yaw_rad: yaw,
                    vel_max_up_mps: Some(speed),
                });
                if let Some(d) = target.p_d_m {
                    if (truth.p_ned_m.z - d).abs() < 0.15 {
                        self.set_mode(now_s, Px4Mode::AutoLoiter);
                        self.auto_target = Some(PositionTarget {
                            vel_max_up_mps: None,
                            ..target
                        });
                    }
                }
                self.command = self.pos_ctl.update(now_s, &target, truth);
            }
            _ => self.command = AttitudeCommand::level(yaw, 0.0),
        }
    }

    fn base_mode(&self) -> MavModeFlag {
        let mut f = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.armed {
            f |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        f |= match self.mode.main_mode() {
            MainMode::Manual | MainMode::Acro => MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
            MainMode::Stabilized | MainMode::Altctl | MainMode::Posctl => {
                MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                    | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
            }
            MainMode::Auto | MainMode::Offboard => {
                MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED
                    | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
                    | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
            }
        };
        f
    }

    /// Whether the pre-arm checks pass at `now_s` (booted for `ready_after_s`).
    pub fn ready(&self, now_s: f64) -> bool {
        now_s + 1e-9 >= self.cfg.ready_after_s
    }

    /// The HEARTBEAT the autopilot sends now.
    pub fn heartbeat(&self) -> Outgoing {
        (
            self.header(),
            MavMessage::HEARTBEAT(mavlink::dialects::common::HEARTBEAT_DATA {
                custom_mode: self.mode.custom_mode(),
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                base_mode: self.base_mode(),
                system_status: if self.armed {
                    MavState::MAV_STATE_ACTIVE
                } else if self.ready(self.last_now_s) {
                    MavState::MAV_STATE_STANDBY
                } else {
                    MavState::MAV_STATE_UNINIT
                },
                mavlink_version: 3,
            }),
        )
    }

    fn autopilot_version(&self) -> Outgoing {
        use mavlink::dialects::common::MavProtocolCapability as C;
        (
            self.header(),
            MavMessage::AUTOPILOT_VERSION(mavlink::dialects::common::AUTOPILOT_VERSION_DATA {
                capabilities: C::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | C::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | C::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                    | C::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
                uid: 0x00d1_1a4d_0000_0001,
                flight_sw_version: 0x0111_0000,
                middleware_sw_version: 0x0111_0000,
                os_sw_version: 0,
                board_version: 0,
                vendor_id: 0,
                product_id: 0,
                flight_custom_version: [0; 8],
                middleware_custom_version: [0; 8],
                os_custom_version: [0; 8],
                uid2: [0; 18],
            }),
        )
    }

    fn stream_message(&self, now_s: f64, s: Stream, t: &VehicleTruth) -> Option<Outgoing> {
        use mavlink::dialects::common as c;
        let time_boot_ms = time_boot_ms(now_s);
        let msg = match s {
            Stream::Heartbeat => return Some(self.heartbeat()),
            Stream::SysStatus => {
                use MavSysStatusSensor as S;
                let sensors = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | S::MAV_SYS_STATUS_SENSOR_3D_MAG
                    | S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | S::MAV_SYS_STATUS_SENSOR_GPS
                    | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | S::MAV_SYS_STATUS_SENSOR_YAW_POSITION
                    | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                    | S::MAV_SYS_STATUS_AHRS
                    | S::MAV_SYS_STATUS_PREARM_CHECK;
                let health = if self.ready(self.last_now_s) {
                    sensors
                } else {
                    sensors - S::MAV_SYS_STATUS_PREARM_CHECK
                };
                MavMessage::SYS_STATUS(c::SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: health,
                    load: 200,
                    voltage_battery: t.battery.map_or(16_200, |b| {
                        (b.voltage_v * 1000.0).round().clamp(0.0, 65_534.0) as u16
                    }),
                    current_battery: t.battery.map_or(-1, |b| {
                        (b.current_a * 100.0).round().clamp(0.0, 32_767.0) as i16
                    }),
                    battery_remaining: t.battery.map_or(100, |b| {
                        (b.remaining_frac * 100.0).round().clamp(0.0, 100.0) as i8
                    }),
                    drop_rate_comm: 0,
                    errors_comm: 0,
                    errors_count1: 0,
                    errors_count2: 0,
                    errors_count3: 0,
                    errors_count4: 0,
                    onboard_control_sensors_present_extended: Default::default(),
                    onboard_control_sensors_enabled_extended: Default::default(),
                    onboard_control_sensors_health_extended: Default::default(),
                })
            }
            Stream::ExtendedSysState => {
                MavMessage::EXTENDED_SYS_STATE(c::EXTENDED_SYS_STATE_DATA {
                    vtol_state: MavVtolState::MAV_VTOL_STATE_MC,
                    landed_state: self.landed.to_mav(),
                })
            }
            Stream::LocalPositionNed => {
                MavMessage::LOCAL_POSITION_NED(c::LOCAL_POSITION_NED_DATA {
                    time_boot_ms,
                    x: t.p_ned_m.x as f32,
                    y: t.p_ned_m.y as f32,
                    z: t.p_ned_m.z as f32,
                    vx: t.v_ned_mps.x as f32,
                    vy: t.v_ned_mps.y as f32,
                    vz: t.v_ned_mps.z as f32,
                })
            }
            Stream::AttitudeQuaternion => {
                let q = t.q_ned_frd.quaternion();
                MavMessage::ATTITUDE_QUATERNION(c::ATTITUDE_QUATERNION_DATA {
                    time_boot_ms,
                    q1: q.w as f32,
                    q2: q.i as f32,
                    q3: q.j as f32,
                    q4: q.k as f32,
                    rollspeed: t.omega_frd_radps.x as f32,
                    pitchspeed: t.omega_frd_radps.y as f32,
                    yawspeed: t.omega_frd_radps.z as f32,
                    repr_offset_q: [0.0; 4],
                })
            }
            Stream::Attitude => {
                let (roll, pitch, yaw) = t.q_ned_frd.euler_angles();
                MavMessage::ATTITUDE(c::ATTITUDE_DATA {
                    time_boot_ms,
                    roll: roll as f32,
                    pitch: pitch as f32,
                    yaw: yaw as f32,
                    rollspeed: t.omega_frd_radps.x as f32,
                    pitchspeed: t.omega_frd_radps.y as f32,
                    yawspeed: t.omega_frd_radps.z as f32,
                })
            }
            Stream::AttitudeTarget => {
                let a = &self.command;
                let q = a.q_ned_frd.quaternion();
                let rates = a.body_rates_frd_radps.unwrap_or_else(Vector3::zeros);
                let mut mask = c::AttitudeTargetTypemask::empty();
                if a.body_rates_frd_radps.is_none() {
                    mask |= c::AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                        | c::AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE;
                    if a.yaw_rate_ff_radps.is_none() {
                        mask |= c::AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE;
                    }
                } else {
                    mask |= c::AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE;
                }
                let yaw_rate = a.yaw_rate_ff_radps.unwrap_or(rates.z);
                MavMessage::ATTITUDE_TARGET(c::ATTITUDE_TARGET_DATA {
                    time_boot_ms,
                    q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
                    body_roll_rate: rates.x as f32,
                    body_pitch_rate: rates.y as f32,
                    body_yaw_rate: yaw_rate as f32,
                    thrust: a.thrust_norm as f32,
                    type_mask: mask,
                })
            }
            Stream::GlobalPositionInt => {
                let g = t.global?;
                let home_alt = self
                    .home
                    .and_then(|h| h.global)
                    .map_or(g.alt_m, |h| h.alt_m);
                MavMessage::GLOBAL_POSITION_INT(c::GLOBAL_POSITION_INT_DATA {
                    time_boot_ms,
                    lat: deg_e7(g.lat_deg),
                    lon: deg_e7(g.lon_deg),
                    alt: metres_to_mm(g.alt_m),
                    relative_alt: metres_to_mm(g.alt_m - home_alt),
                    vx: mps_to_cms(t.v_ned_mps.x),
                    vy: mps_to_cms(t.v_ned_mps.y),
                    vz: mps_to_cms(t.v_ned_mps.z),
                    hdg: heading_cdeg(yaw_of(&t.q_ned_frd)),
                })
            }
            Stream::HomePosition => {
                let h = self.home?;
                let g = h.global.unwrap_or(GlobalPosition {
                    lat_deg: 0.0,
                    lon_deg: 0.0,
                    alt_m: 0.0,
                });
                let q = UnitQuaternion::from_euler_angles(0.0, 0.0, h.yaw_rad);
                let q = q.quaternion();
                MavMessage::HOME_POSITION(c::HOME_POSITION_DATA {
                    latitude: deg_e7(g.lat_deg),
                    longitude: deg_e7(g.lon_deg),
                    altitude: metres_to_mm(g.alt_m),
                    x: h.p_ned_m.x as f32,
                    y: h.p_ned_m.y as f32,
                    z: h.p_ned_m.z as f32,
                    q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
                    approach_x: 0.0,
                    approach_y: 0.0,
                    approach_z: 0.0,
                    time_usec: time_us(now_s),
                })
            }
        };
        Some((self.header(), msg))
    }
}

/// MAV_MODE_FLAG_CUSTOM_MODE_ENABLED as the bit in DO_SET_MODE's param1.
pub const MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: u8 = 1;

fn stream_index(s: Stream) -> usize {
    STREAMS.iter().position(|x| *x == s).unwrap_or(0)
}

/// A STATUSTEXT message (text cut to the field's 50 bytes).
pub fn statustext(severity: MavSeverity, text: &str) -> MavMessage {
    let mut buf = [0u8; 50];
    let bytes = text.as_bytes();
    let n = bytes.len().min(50);
    buf[..n].copy_from_slice(&bytes[..n]);
    MavMessage::STATUSTEXT(mavlink::dialects::common::STATUSTEXT_DATA {
        severity,
        text: buf.into(),
        id: 0,
        chunk_seq: 0,
    })
}

/// `time_boot_ms` from seconds since boot (wraps like PX4's u32).
pub fn time_boot_ms(now_s: f64) -> u32 {
    ((now_s.max(0.0) * 1000.0) as u64 & 0xffff_ffff) as u32
}

/// Microseconds since boot.
pub fn time_us(now_s: f64) -> u64 {
    (now_s.max(0.0) * 1e6) as u64
}

/// Nanoseconds since boot (TIMESYNC's clock).
pub fn time_ns(now_s: f64) -> i64 {
    (now_s.max(0.0) * 1e9) as i64
}

/// Degrees to 1e-7 degrees.
pub fn deg_e7(deg: f64) -> i32 {
    (deg * 1e7)
        .round()
        .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
}

/// Metres to millimetres.
pub fn metres_to_mm(m: f64) -> i32 {
    (m * 1e3)
        .round()
        .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
}

/// m/s to cm/s, saturated to i16.
pub fn mps_to_cms(v: f64) -> i16 {
    (v * 100.0)
        .round()
        .clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
}

/// A heading in radians to centidegrees 0..35999.
pub fn heading_cdeg(rad: f64) -> u16 {
    let d = rad.to_degrees().rem_euclid(360.0);
    ((d * 100.0).round() as u32 % 36_000) as u16
}
