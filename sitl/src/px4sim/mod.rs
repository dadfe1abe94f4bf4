//! The simulator end of PX4's simulator MAVLink API (the interface jMAVSim and Gazebo Classic
//! use, PX4's `simulator_mavlink` module on the other side): real PX4 firmware flies the world's
//! vehicle at motor level. Pure: no socket, no clock; the shell (`dynland-sitl --px4-sim`) owns
//! the TCP connection and the pacing.
//!
//! The protocol, as PX4 v1.17's `SimulatorMavlink.cpp` runs it:
//! - PX4 connects (TCP client) and sends one HEARTBEAT; the simulator then streams sensors.
//! - Every lockstep step (1 / `sensors.imu_rate_hz`, 4 ms by default) the simulator sends one
//!   HIL_SENSOR (id 0) whose `time_usec` *is* PX4's clock, with the accelerometer and gyro always
//!   and the magnetometer and barometer bits set at their own rates; HIL_GPS at its rate;
//!   HIL_STATE_QUATERNION (ground truth, for PX4's log only) at the interval PX4 asks for with
//!   SET_MESSAGE_INTERVAL.
//! - PX4 answers each step with HIL_ACTUATOR_CONTROLS (motor outputs 0..1 in PX4's quad-X order
//!   front-right, rear-left, front-left, rear-right; the armed bit in `mode`; `flags` bit 0 =
//!   lockstep). Once the first one has arrived, the simulator steps only after the answer to the
//!   previous step (lockstep): a slow PX4 slows the world, never the reverse.
//!
//! Units: accel m/s^2 and gyro rad/s in FRD (level at rest: z = -9.81), mag gauss FRD, pressure
//! hPa, temperature degC, pressure altitude m; HIL_GPS lat/lon degE7, alt mm AMSL, eph/epv cm,
//! speeds cm/s, course cdeg.

pub mod sensors;

use mavlink::dialects::common::{
    HilActuatorControlsFlags, HilSensorUpdatedFlags, MavCmd, MavMessage, MavModeFlag, HIL_GPS_DATA,
    HIL_SENSOR_DATA, HIL_STATE_QUATERNION_DATA,
};
use mavlink::MavHeader;
use nalgebra::{UnitQuaternion, Vector3};

use crate::geo::GeodeticOrigin;
use crate::scenario::SensorsConfig;
use crate::world::World;
use sensors::SensorModels;

/// MAVLink message id of HIL_STATE_QUATERNION (PX4 asks for it by id).
pub const HIL_STATE_QUATERNION_ID: u32 = 115;

/// UTC time of the simulated world's t = 0 in HIL_GPS (2026-01-01T00:00:00Z), µs: fixed, so
/// that a seed replays exactly.
pub const GPS_UTC_EPOCH_US: u64 = 1_767_225_600_000_000;

/// What PX4 last commanded (HIL_ACTUATOR_CONTROLS).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuators {
    /// PX4's clock when it sent them, µs.
    pub time_usec: u64,
    /// Armed (MAV_MODE_FLAG_SAFETY_ARMED in `mode`).
    pub armed: bool,
    /// Motor outputs 0..1, PX4 quad-X order.
    pub motors: [f64; 4],
    /// PX4 runs in lockstep (`flags` bit 0).
    pub lockstep: bool,
}

/// What a message from PX4 was.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FromPx4 {
    /// Its HEARTBEAT (sent once, when it connects).
    Heartbeat,
    /// Actuator outputs.
    Actuators(Actuators),
    /// It asked for HIL_STATE_QUATERNION every `interval_s` (0: stop).
    StateInterval {
        /// The interval, s.
        interval_s: f64,
    },
    /// A message the simulator has no use for.
    Ignored,
}

/// Counters for the shell's report.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct BridgeStats {
    /// HIL_SENSOR messages sent.
    pub hil_sensor: u64,
    /// HIL_GPS messages sent.
    pub hil_gps: u64,
    /// HIL_STATE_QUATERNION messages sent.
    pub hil_state: u64,
    /// HIL_ACTUATOR_CONTROLS received.
    pub actuators: u64,
    /// Actuator messages with non-finite or out-of-range motor outputs (clamped or dropped).
    pub bad_actuators: u64,
}

/// The bridge's state (module docs).
#[derive(Debug, Clone)]
pub struct Px4SimBridge {
    cfg: SensorsConfig,
    origin: GeodeticOrigin,
    sensors: SensorModels,
    header: MavHeader,
    step_s: f64,
    next_mag_s: f64,
    next_baro_s: f64,
    last_baro_s: f64,
    next_gps_s: f64,
    last_gps_s: f64,
    state_interval_s: Option<f64>,
    next_state_s: f64,
    connected: bool,
    actuators: Option<Actuators>,
    stats: BridgeStats,
    /// The truth at the previous HIL_SENSOR (attitude, velocity), for the step's IMU.
    prev: Option<(UnitQuaternion<f64>, Vector3<f64>)>,
    /// What the sensors' ranges clipped off so far (rotation, rad, and velocity change, m/s, in
    /// the body frame), carried into the next samples.
    carry: (Vector3<f64>, Vector3<f64>),
}

/// MAVLink system id the simulator's messages carry (PX4 ignores it; Gazebo Classic uses 1).
const SIM_SYSTEM_ID: u32 = 1;
/// MAVLink component id of the simulator's messages.
const SIM_COMPONENT_ID: u8 = 51;

impl Px4SimBridge {
    /// The bridge for a world whose geodetic origin is `origin`, with the scenario's sensors and
    /// the world's seed (the sensors use stream 7).
    pub fn new(cfg: &SensorsConfig, origin: GeodeticOrigin, seed: u64) -> Self {
        Self {
            cfg: cfg.clone(),
            origin,
            sensors: SensorModels::new(cfg, seed),
            header: MavHeader {
                system_id: SIM_SYSTEM_ID,
                component_id: SIM_COMPONENT_ID,
                sequence: 0,
            },
            step_s: 1.0 / cfg.imu_rate_hz,
            next_mag_s: 0.0,
            next_baro_s: 0.0,
            last_baro_s: 0.0,
            next_gps_s: 0.0,
            last_gps_s: 0.0,
            state_interval_s: None,
            next_state_s: 0.0,
            connected: false,
            actuators: None,
            stats: BridgeStats::default(),
            prev: None,
            carry: (Vector3::zeros(), Vector3::zeros()),
        }
    }

    /// The lockstep step: one HIL_SENSOR per step, s.
    pub fn step_s(&self) -> f64 {
        self.step_s
    }

    /// Whether PX4's HEARTBEAT has arrived (sensors flow from then on).
    pub fn connected(&self) -> bool {
        self.connected
    }

    /// Whether the world steps only after PX4's answer (its first actuator message arrived).
    pub fn in_lockstep(&self) -> bool {
        self.actuators.is_some()
    }

    /// PX4's last actuator outputs.
    pub fn actuators(&self) -> Option<Actuators> {
        self.actuators
    }

    /// The counters.
    pub fn stats(&self) -> BridgeStats {
        self.stats
    }

    /// The header the simulator's messages are sent with (sequence advanced per message).
    pub fn next_header(&mut self) -> MavHeader {
        let h = self.header;
        self.header.sequence = self.header.sequence.wrapping_add(1);
        h
    }

    /// One message from PX4.
    pub fn handle(&mut self, msg: &MavMessage) -> FromPx4 {
        match msg {
            MavMessage::HEARTBEAT(_) => {
                self.connected = true;
                FromPx4::Heartbeat
            }
            MavMessage::HIL_ACTUATOR_CONTROLS(a) => {
                self.connected = true;
                self.stats.actuators += 1;
                let mut motors = [0.0; 4];
                let mut bad = false;
                for (m, c) in motors.iter_mut().zip(a.controls.iter()) {
                    let v = f64::from(*c);
                    if !v.is_finite() || !(-0.01..=1.01).contains(&v) {
                        bad = true;
                    }
                    *m = if v.is_finite() {
                        v.clamp(0.0, 1.0)
                    } else {
                        0.0
                    };
                }
                if bad {
                    self.stats.bad_actuators += 1;
                }
                let act = Actuators {
                    time_usec: a.time_usec,
                    armed: a.mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                    motors,
                    lockstep: a
                        .flags
                        .contains(HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP),
                };
                self.actuators = Some(act);
                FromPx4::Actuators(act)
            }
            MavMessage::COMMAND_LONG(c)
                if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                    && c.param1.round() as i64 == i64::from(HIL_STATE_QUATERNION_ID) =>
            {
                let us = f64::from(c.param2);
                self.state_interval_s = (us > 0.0).then_some(us * 1e-6);
                FromPx4::StateInterval {
                    interval_s: self.state_interval_s.unwrap_or(0.0),
                }
            }
            _ => FromPx4::Ignored,
        }
    }

    /// The messages due at the world's present time (call once per lockstep step, after the
    /// world stepped): HIL_SENSOR always, HIL_GPS and HIL_STATE_QUATERNION when due. `out` is
    /// appended to.
    pub fn messages(&mut self, world: &World, out: &mut Vec<MavMessage>) {
        let t = world.time_s();
        let eps = 1e-9;
        let time_usec = (t * 1e6).round().max(1.0) as u64;
        let s = world.quad_state();
        let collective = world.motor_state().collective_norm;
        let (f_true, w_true) = step_imu_truth(self.prev, &s, self.step_s);
        self.prev = Some((s.q_ned_frd, s.v_ned_mps));
        let noisy = self.sensors.imu(&f_true, &w_true, collective, self.step_s);
        // A contact's snap can exceed the ranges for one sample: what is clipped is carried
        // into the next samples (as a landing gear's compliance spreads the impact), so that
        // the integral PX4 takes stays the world's. The limits stay inside PX4's int16 packing
        // (exactly 16 g or 2000 deg/s wraps around to the opposite sign).
        let dt = self.step_s;
        let (f_frd, cf) = clip_carry(
            noisy.accel_frd_mps2 + self.carry.1 / dt,
            ACCEL_CLIP_MPS2,
            dt,
        );
        let (w_frd, cw) = clip_carry(
            noisy.gyro_frd_radps + self.carry.0 / dt,
            GYRO_CLIP_RADPS,
            dt,
        );
        self.carry = (cw, cf);
        let imu = sensors::ImuSample {
            accel_frd_mps2: f_frd,
            gyro_frd_radps: w_frd,
        };
        let mut fields = HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XACC
            | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_YACC
            | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_ZACC
            | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XGYRO
            | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_YGYRO
            | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_ZGYRO;
        let mut msg = HIL_SENSOR_DATA {
            time_usec,
            xacc: imu.accel_frd_mps2.x as f32,
            yacc: imu.accel_frd_mps2.y as f32,
            zacc: imu.accel_frd_mps2.z as f32,
            xgyro: imu.gyro_frd_radps.x as f32,
            ygyro: imu.gyro_frd_radps.y as f32,
            zgyro: imu.gyro_frd_radps.z as f32,
            fields_updated: fields,
            id: 0,
            ..HIL_SENSOR_DATA::default()
        };
        if t + eps >= self.next_mag_s {
            let b = self.sensors.mag(&s.q_ned_frd);
            msg.xmag = b.x as f32;
            msg.ymag = b.y as f32;
            msg.zmag = b.z as f32;
            fields |= HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XMAG
                | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_YMAG
                | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_ZMAG;
            self.next_mag_s = next_due(self.next_mag_s, t, self.cfg.mag_rate_hz);
        }
        let alt_m = self.origin.ned_to_geodetic(&s.p_ned_m).alt_m;
        if t + eps >= self.next_baro_s {
            let b = self.sensors.baro(alt_m, t - self.last_baro_s);
            self.last_baro_s = t;
            msg.abs_pressure = b.pressure_hpa as f32;
            msg.pressure_alt = b.pressure_alt_m as f32;
            msg.temperature = b.temperature_degc as f32;
            fields |= HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_ABS_PRESSURE
                | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_PRESSURE_ALT
                | HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_TEMPERATURE;
            self.next_baro_s = next_due(self.next_baro_s, t, self.cfg.baro_rate_hz);
        }
        msg.fields_updated = fields;
        out.push(MavMessage::HIL_SENSOR(msg));
        self.stats.hil_sensor += 1;

        if t + eps >= self.next_gps_s {
            let e = self.sensors.gps(t - self.last_gps_s);
            self.last_gps_s = t;
            let p = s.p_ned_m + e.p_err_ned_m;
            let v = s.v_ned_mps + e.v_err_ned_mps;
            let g = self.origin.ned_to_geodetic(&p);
            let ground_mps = v.xy().norm();
            let cog_cdeg = if ground_mps > 0.2 {
                (v.y.atan2(v.x).to_degrees().rem_euclid(360.0) * 100.0).round() as u16 % 36000
            } else {
                u16::MAX
            };
            out.push(MavMessage::HIL_GPS(HIL_GPS_DATA {
                time_usec: GPS_UTC_EPOCH_US + time_usec,
                lat: (g.lat_rad.to_degrees() * 1e7).round() as i32,
                lon: (g.lon_rad.to_degrees() * 1e7).round() as i32,
                alt: (g.alt_m * 1e3).round() as i32,
                eph: (self.cfg.gps_eph_m * 100.0).round().clamp(0.0, 65534.0) as u16,
                epv: (self.cfg.gps_epv_m * 100.0).round().clamp(0.0, 65534.0) as u16,
                vel: (ground_mps * 100.0).round().clamp(0.0, 65534.0) as u16,
                vn: cm_i16(v.x),
                ve: cm_i16(v.y),
                vd: cm_i16(v.z),
                cog: cog_cdeg,
                fix_type: 3,
                satellites_visible: self.cfg.gps_satellites,
                id: 0,
                yaw: 0,
            }));
            self.stats.hil_gps += 1;
            self.next_gps_s = next_due(self.next_gps_s, t, self.cfg.gps_rate_hz);
        }

        if let Some(dt) = self.state_interval_s {
            if t + eps >= self.next_state_s {
                out.push(MavMessage::HIL_STATE_QUATERNION(
                    self.truth_message(world, time_usec),
                ));
                self.stats.hil_state += 1;
                self.next_state_s = next_due(self.next_state_s, t, 1.0 / dt);
            }
        }
    }

    /// HIL_STATE_QUATERNION: the world's truth (PX4 logs it as its ground truth).
    fn truth_message(&self, world: &World, time_usec: u64) -> HIL_STATE_QUATERNION_DATA {
        let s = world.quad_state();
        let g = self.origin.ned_to_geodetic(&s.p_ned_m);
        let q = s.q_ned_frd.into_inner();
        let air = (s.v_ned_mps - world.wind_at_quad()).norm();
        let mg = |a: f64| {
            (a / crate::quad::GRAVITY_MPS2 * 1000.0)
                .round()
                .clamp(-32767.0, 32767.0) as i16
        };
        let f: Vector3<f64> = s.specific_force_frd_mps2;
        HIL_STATE_QUATERNION_DATA {
            time_usec,
            attitude_quaternion: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            rollspeed: s.omega_frd_radps.x as f32,
            pitchspeed: s.omega_frd_radps.y as f32,
            yawspeed: s.omega_frd_radps.z as f32,
            lat: (g.lat_rad.to_degrees() * 1e7).round() as i32,
            lon: (g.lon_rad.to_degrees() * 1e7).round() as i32,
            alt: (g.alt_m * 1e3).round() as i32,
            vx: cm_i16(s.v_ned_mps.x),
            vy: cm_i16(s.v_ned_mps.y),
            vz: cm_i16(s.v_ned_mps.z),
            ind_airspeed: (air * 100.0).round().clamp(0.0, 65534.0) as u16,
            true_airspeed: (air * 100.0).round().clamp(0.0, 65534.0) as u16,
            xacc: mg(f.x),
            yacc: mg(f.y),
            zacc: mg(f.z),
        }
    }
}

/// Largest rate PX4's simulated gyro 0 can carry (its int16 FIFO: 2000 deg/s), rad/s.
pub const GYRO_RANGE_RADPS: f64 = 2000.0 * std::f64::consts::PI / 180.0;
/// Largest specific force PX4's simulated accelerometer 0 can carry (16 g), m/s^2.
pub const ACCEL_RANGE_MPS2: f64 = 16.0 * crate::quad::GRAVITY_MPS2;
/// What the simulator sends at most: 98 % of [`GYRO_RANGE_RADPS`] (PX4 packs the value into an
/// int16 of 2000 / 32768 deg/s: the full range overflows to the opposite sign).
pub const GYRO_CLIP_RADPS: f64 = 0.98 * GYRO_RANGE_RADPS;
/// What the simulator sends at most: 98 % of [`ACCEL_RANGE_MPS2`] (int16 of g / 2048).
pub const ACCEL_CLIP_MPS2: f64 = 0.98 * ACCEL_RANGE_MPS2;

/// What an ideal IMU integrating over the step measures (module docs): the mean body rate
/// ω = Log(q₀⁻¹ q₁) / Δt and the mean specific force f = R_mid^T ((v₁ - v₀) / Δt - g), so that
/// PX4 integrating them gets the world's attitude and velocity change exactly, also across a
/// contact (where the world snaps the vehicle onto the deck). Without a previous sample: the
/// instantaneous truth.
fn step_imu_truth(
    prev: Option<(UnitQuaternion<f64>, Vector3<f64>)>,
    s: &crate::world::QuadState,
    dt_s: f64,
) -> (Vector3<f64>, Vector3<f64>) {
    let Some((q0, v0)) = prev.filter(|_| dt_s > 0.0) else {
        return (s.specific_force_frd_mps2, s.omega_frd_radps);
    };
    let dq = q0.inverse() * s.q_ned_frd;
    let w = dq.scaled_axis() / dt_s;
    let q_mid = q0 * UnitQuaternion::from_scaled_axis(dq.scaled_axis() * 0.5);
    let a_ned = (s.v_ned_mps - v0) / dt_s;
    let f = q_mid.inverse() * (a_ned - Vector3::new(0.0, 0.0, crate::quad::GRAVITY_MPS2));
    (f, w)
}

/// `x` clipped to +-`range` per axis, and what was clipped off times `dt_s`.
fn clip_carry(x: Vector3<f64>, range: f64, dt_s: f64) -> (Vector3<f64>, Vector3<f64>) {
    let c = x.map(|v| v.clamp(-range, range));
    (c, (x - c) * dt_s)
}

/// The next due time of a stream at `rate_hz` after it fired at `t` (its schedule `due`; a late
/// step never bunches samples).
fn next_due(due: f64, t: f64, rate_hz: f64) -> f64 {
    let period = 1.0 / rate_hz;
    let mut next = due + period;
    if next <= t {
        next = t + period;
    }
    next
}

/// Metres per second to centimetres per second in an i16 (saturated).
fn cm_i16(v_mps: f64) -> i16 {
    (v_mps * 100.0).round().clamp(-32767.0, 32767.0) as i16
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;
    use mavlink::dialects::common::{COMMAND_LONG_DATA, HIL_ACTUATOR_CONTROLS_DATA};

    fn world() -> (World, SensorsConfig) {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../params/scenarios/moving.toml"
        ))
        .unwrap();
        let scn = Scenario::from_toml_str(&text, "moving.toml").unwrap();
        let cfg = scn.sensors.clone().unwrap();
        (World::new(&scn, 1).unwrap(), cfg)
    }

    fn count(msgs: &[MavMessage]) -> (usize, usize, usize, usize, usize) {
        let mut c = (0, 0, 0, 0, 0);
        for m in msgs {
            match m {
                MavMessage::HIL_SENSOR(s) => {
                    c.0 += 1;
                    if s.fields_updated
                        .contains(HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_XMAG)
                    {
                        c.1 += 1;
                    }
                    if s.fields_updated
                        .contains(HilSensorUpdatedFlags::HIL_SENSOR_UPDATED_ABS_PRESSURE)
                    {
                        c.2 += 1;
                    }
                }
                MavMessage::HIL_GPS(_) => c.3 += 1,
                MavMessage::HIL_STATE_QUATERNION(_) => c.4 += 1,
                _ => {}
            }
        }
        c
    }

    #[test]
    fn rates_follow_the_config_and_the_state_interval_request() {
        // Given the moving scenario's sensors (250 / 100 / 50 / 10 Hz), when 2 s are stepped
        // after PX4 asked for HIL_STATE_QUATERNION every 5 ms, then each stream comes at its
        // rate (to one sample) and every HIL_SENSOR is 4000 us after the previous one.
        let (mut w, cfg) = world();
        let mut b = Px4SimBridge::new(&cfg, w.geodetic_origin(), 1);
        let req = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            param1: HIL_STATE_QUATERNION_ID as f32,
            param2: 5000.0,
            ..COMMAND_LONG_DATA::default()
        });
        assert_eq!(b.handle(&req), FromPx4::StateInterval { interval_s: 0.005 });
        let mut out = Vec::new();
        let mut last_t = 0u64;
        for _ in 0..500 {
            w.step(b.step_s()).unwrap();
            let n = out.len();
            b.messages(&w, &mut out);
            if let Some(MavMessage::HIL_SENSOR(s)) = out.get(n) {
                if last_t > 0 {
                    assert_eq!(s.time_usec - last_t, 4000);
                }
                last_t = s.time_usec;
            } else {
                panic!("no HIL_SENSOR first");
            }
        }
        let (imu, mag, baro, gps, state) = count(&out);
        assert_eq!(imu, 500);
        assert!((199..=201).contains(&mag), "{mag}");
        assert!((99..=101).contains(&baro), "{baro}");
        assert!((19..=21).contains(&gps), "{gps}");
        assert!((399..=401).contains(&state), "{state}");
    }

    #[test]
    fn a_touchdown_snap_reaches_the_integrated_gyro() {
        // Given the quad tilted 15 deg nose down, sinking onto the deck centre, when the world
        // snaps it level on contact (a 12 deg turn in one 4 ms step: 52 rad/s, beyond the
        // gyro's range), then the bridge's noise-free step rates, clipped and carried, integrated
        // as PX4 does, end at the world's attitude, and its step accelerations at the world's
        // velocity (1 cm/s); no sample exceeds what PX4's int16 packing holds.
        let (mut w, _) = world();
        let plat = w.platform_pose();
        let c = w.platform_geometry().deck_centre_plat_m();
        let above = plat.plat_to_ned(&(c + Vector3::new(0.0, 0.0, -0.07)));
        w.place_quad(crate::world::QuadInit {
            p_ned_m: above,
            v_ned_mps: Vector3::new(0.0, 0.0, 0.3),
            q_ned_frd: UnitQuaternion::from_euler_angles(-0.13, -0.17, 0.5),
            omega_frd_radps: Vector3::new(0.0, -1.0, 0.0),
            thrust_norm: 0.3,
        })
        .unwrap();
        let dt = 0.004;
        let s0 = w.quad_state();
        let mut q = s0.q_ned_frd;
        let mut v = s0.v_ned_mps;
        let mut prev = Some((s0.q_ned_frd, s0.v_ned_mps));
        let mut carry = (Vector3::zeros(), Vector3::zeros());
        let mut touched = false;
        for _ in 0..100 {
            w.step(dt).unwrap();
            let s = w.quad_state();
            touched |= s.contact != crate::world::ContactState::Airborne;
            let (f, om) = step_imu_truth(prev, &s, dt);
            prev = Some((s.q_ned_frd, s.v_ned_mps));
            let (f, cf) = clip_carry(f + carry.1 / dt, ACCEL_CLIP_MPS2, dt);
            let (om, cw) = clip_carry(om + carry.0 / dt, GYRO_CLIP_RADPS, dt);
            carry = (cw, cf);
            assert!(om.amax() <= GYRO_CLIP_RADPS && f.amax() <= ACCEL_CLIP_MPS2);
            let q_mid = q * UnitQuaternion::from_scaled_axis(om * dt * 0.5);
            q *= UnitQuaternion::from_scaled_axis(om * dt);
            v += (q_mid * f + Vector3::new(0.0, 0.0, crate::quad::GRAVITY_MPS2)) * dt;
        }
        let s = w.quad_state();
        assert!(touched, "the quad reached the deck");
        // 0.3 deg: the integration composes 4 ms rotation vectors (the step's mean rate, as an
        // IMU's delta angle); coning over a 40 deg/s yaw drifts by about 0.1 deg here.
        assert!(
            s.q_ned_frd.angle_to(&q).to_degrees() < 0.3,
            "{:?} vs {:?}",
            s.q_ned_frd.euler_angles(),
            q.euler_angles()
        );
        assert!((s.v_ned_mps - v).norm() < 0.01, "{} vs {}", s.v_ned_mps, v);
    }

    #[test]
    fn actuators_arm_and_clamp() {
        // Given PX4's answer with the armed bit and one output out of range, when handled, then
        // the bridge is in lockstep, armed, the output is clamped and counted as bad.
        let (w, cfg) = world();
        let mut b = Px4SimBridge::new(&cfg, w.geodetic_origin(), 1);
        assert!(!b.in_lockstep());
        let mut controls = [0.0f32; 16];
        controls[0] = 0.6;
        controls[1] = 0.5;
        controls[2] = 1.7;
        controls[3] = f32::NAN;
        let m = MavMessage::HIL_ACTUATOR_CONTROLS(HIL_ACTUATOR_CONTROLS_DATA {
            time_usec: 8000,
            flags: HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
            controls,
            mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        });
        let FromPx4::Actuators(a) = b.handle(&m) else {
            panic!("not actuators");
        };
        assert!(a.armed && a.lockstep && b.in_lockstep());
        assert_eq!(a.motors, [0.6f32 as f64, 0.5, 1.0, 0.0]);
        assert_eq!(b.stats().bad_actuators, 1);
    }
}
