//! The world stepper: one simulated step of everything the app talks to, in one fixed order, for
//! the simulator binary (`dynland-sitl`, real time over UDP/TCP) and the in-process campaign
//! runner (lockstep, in-memory queues). Pure: no clock, no I/O; the shell hands in the messages
//! it received and sends what the step returns.
//!
//! One [`WorldStepper::step`]:
//! 1. the autopilot's events since the last step are taken (for the shell to log);
//! 2. the world is driven by the emulated autopilot's outputs (armed, attitude setpoint);
//! 3. the physics advances `dt` (substepped by the world);
//! 4. the autopilot's telemetry at the new time, from its estimate of the world's truth (the
//!    scenario's `[telemetry]` errors, [`crate::px4::ekf`]);
//! 5. the ground vehicle's HEARTBEAT and one GLOBAL_POSITION_INT per GPS fix the world made;
//! 6. the camera: at each frame time, the poses to render the frame from (the truth at its
//!    exposure), whether a bundle tag is fully in view, and the world's first-visibility time.
//!
//! Messages from the app are handed in with [`WorldStepper::handle`] before the step; the replies
//! go back on the link they came from.

use crate::camera::{BodyState, CameraConfig, PlatformPose as CameraPlatformPose, Renderer};
use crate::camera::{CameraError, SceneGeometry};
use crate::geo::GeodeticOrigin;
use crate::px4::ekf::EkfErrors;
use crate::px4::{
    AttitudeCommand, GlobalPosition, Outgoing, Px4Config, Px4ConfigError, Px4Emulator, Px4Event,
    RoverConfig, RoverEmulator, RoverFix, VehicleTruth,
};
use crate::quad::AttitudeSetpoint;
use crate::scenario::Scenario;
use crate::view::{camera_poses, scene_of};
use crate::world::{seeded_spread, ContactState, World};
use crate::SitlError;
use mavlink::dialects::common::MavMessage;
use mavlink::MavHeader;
use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Setup failures of a [`WorldStepper`].
#[derive(Debug, thiserror::Error)]
pub enum StepperError {
    /// The world (scenario) could not be built or stepped.
    #[error(transparent)]
    World(#[from] SitlError),
    /// The autopilot emulator's settings.
    #[error(transparent)]
    Px4(#[from] Px4ConfigError),
    /// The camera model or the scene.
    #[error("camera: {0}")]
    Camera(#[from] CameraError),
    /// The ground vehicle's system id is the autopilot's.
    #[error("the ground vehicle's system id {0} is the autopilot's; pick another")]
    SameSystemId(u8),
}

/// What the stepper is built from.
#[derive(Debug, Clone)]
pub struct StepperConfig {
    /// The emulated autopilot.
    pub px4: Px4Config,
    /// Use the world's hover thrust for the emulator's own AUTO modes (PX4's converged hover
    /// estimate); MPC_THR_HOVER (PARAM_VALUE) is then that value with the scenario's seeded
    /// `autopilot.hover_param_error_frac`, unless `px4.hover_param_norm` says what it is.
    pub px4_hover_from_world: bool,
    /// The ground vehicle's MAVLink side.
    pub rover: RoverConfig,
    /// The camera model (its frame rate schedules the frames); `None`: no camera.
    pub camera: Option<CameraConfig>,
    /// A real autopilot flies the vehicle at motor level ([`WorldStepper::set_actuators`], PX4's
    /// simulator interface, [`crate::px4sim`]): the emulated PX4 is off (no telemetry, no
    /// replies, its setpoint unused).
    pub external_autopilot: bool,
}

impl Default for StepperConfig {
    fn default() -> Self {
        Self {
            px4: Px4Config::default(),
            px4_hover_from_world: true,
            rover: RoverConfig::default(),
            camera: Some(CameraConfig::default()),
            external_autopilot: false,
        }
    }
}

/// A camera frame whose exposure time has come: what to render it from.
#[derive(Debug, Clone, Copy)]
pub struct FrameDue {
    /// Frame number (frame times are `frame_id / fps`; late frames are skipped).
    pub frame_id: u64,
    /// Exposure time (world time), s.
    pub t_s: f64,
    /// The quadrotor's true pose and rates at the exposure.
    pub body: BodyState,
    /// The platform's true pose and rates at the exposure.
    pub platform: CameraPlatformPose,
    /// Whether a bundle tag is fully inside the image (truth, for the outcome and diagnostics).
    pub tag_visible: bool,
}

/// What one step produced, for the shell to send (buffers reused across steps).
#[derive(Debug, Default)]
pub struct StepOutput {
    /// The autopilot's telemetry (offboard and GCS links).
    pub autopilot: Vec<Outgoing>,
    /// The ground vehicle's messages (on the link the shell routes them to).
    pub rover: Vec<Outgoing>,
    /// The camera frame due at this step, if any.
    pub frame: Option<FrameDue>,
    /// The autopilot's events since the last step (armed, mode changes, failsafes).
    pub events: Vec<Px4Event>,
}

impl StepOutput {
    fn clear(&mut self) {
        self.autopilot.clear();
        self.rover.clear();
        self.frame = None;
        self.events.clear();
    }
}

/// The camera's frame clock and its tag-visibility probe.
#[derive(Debug, Clone)]
struct CameraSchedule {
    fps_hz: f64,
    next_frame: u64,
    scene: SceneGeometry,
    /// A projection-only renderer (its noise stream is never used).
    probe: Renderer,
}

/// World, emulated PX4, ground vehicle and camera clock, stepped together (module docs).
#[derive(Debug)]
pub struct WorldStepper {
    world: World,
    origin: GeodeticOrigin,
    px4: Px4Emulator,
    ekf: Option<EkfErrors>,
    rover: RoverEmulator,
    camera: Option<CameraSchedule>,
    external: bool,
}

impl WorldStepper {
    /// Builds the world of `scenario` with `seed`, its autopilot, ground vehicle and camera clock.
    pub fn new(scenario: &Scenario, seed: u64, cfg: &StepperConfig) -> Result<Self, StepperError> {
        let world = World::new(scenario, seed)?;
        let origin = world.geodetic_origin();
        let mut px4_cfg = cfg.px4;
        if cfg.px4_hover_from_world {
            let hover = world.hover_thrust_norm();
            px4_cfg.hover_thrust_norm = hover;
            // MPC_THR_HOVER as saved by a PX4 at another battery state (stream 5), unless the
            // shell says what it is.
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(5);
            let err = scenario
                .autopilot
                .as_ref()
                .map_or(0.0, |a| a.hover_param_error_frac);
            let e = seeded_spread(&mut rng, err);
            if px4_cfg.hover_param_norm.is_none() && err > 0.0 {
                px4_cfg.hover_param_norm = Some((hover * (1.0 + e)).clamp(0.05, 0.95));
            }
        }
        if cfg.rover.system_id == px4_cfg.system_id {
            return Err(StepperError::SameSystemId(cfg.rover.system_id));
        }
        let px4 = Px4Emulator::new(&px4_cfg)?;
        let rover = RoverEmulator::new(&cfg.rover);
        let ekf = scenario.telemetry.as_ref().map(|t| EkfErrors::new(t, seed));
        let camera = match &cfg.camera {
            None => None,
            Some(c) => {
                let scene = scene_of(&world);
                scene.validate()?;
                Some(CameraSchedule {
                    fps_hz: c.fps_hz,
                    next_frame: 0,
                    scene,
                    probe: Renderer::with_seed(c, seed)?,
                })
            }
        };
        Ok(Self {
            world,
            origin,
            px4,
            ekf,
            rover,
            camera,
            external: cfg.external_autopilot,
        })
    }

    /// The world.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The emulated autopilot.
    pub fn px4(&self) -> &Px4Emulator {
        &self.px4
    }

    /// The renderer's scene (platform and tags), when the stepper has a camera.
    pub fn scene(&self) -> Option<&SceneGeometry> {
        self.camera.as_ref().map(|c| &c.scene)
    }

    /// World time, s (the emulated autopilot's boot time).
    pub fn time_s(&self) -> f64 {
        self.world.time_s()
    }

    /// One message from the app (or a GCS) at the current time; the autopilot's replies.
    /// (None with an external autopilot.)
    pub fn handle(&mut self, from: &MavHeader, msg: &MavMessage) -> Vec<Outgoing> {
        if self.external {
            return Vec::new();
        }
        self.px4.handle(self.world.time_s(), from, msg)
    }

    /// An external autopilot's outputs (`external_autopilot`): armed, and the motor commands
    /// 0..1 in PX4's quad-X order, held until the next call.
    pub fn set_actuators(&mut self, armed: bool, motors: [f64; 4]) -> Result<(), SitlError> {
        self.world.set_motor_commands(motors)?;
        self.world.set_armed(armed);
        Ok(())
    }

    /// One step of `dt_s` (module docs); `out` is cleared first.
    pub fn step(&mut self, dt_s: f64, out: &mut StepOutput) -> Result<(), SitlError> {
        out.clear();
        if !self.external {
            out.events.extend(self.px4.take_events());
            self.world.set_armed(self.px4.armed());
            // A setpoint the world rejects keeps the previous one (the shells log nothing more).
            let _ = self
                .world
                .set_setpoint(to_world_setpoint(&self.px4.attitude_command()));
        }
        self.world.step(dt_s)?;
        let now = self.world.time_s();
        if !self.external {
            let truth = truth_of(&self.world, &self.origin);
            let estimate = match self.ekf.as_mut() {
                Some(e) => {
                    e.advance(dt_s);
                    let mut est = e.estimate(&truth);
                    est.global = Some(global_of(&self.origin, &est.p_ned_m));
                    est
                }
                None => truth,
            };
            out.autopilot.extend(self.px4.tick(now, &estimate));
        }
        out.rover.extend(self.rover.tick(now));
        while let Some(fix) = self.world.poll_gps() {
            let p = Vector3::new(fix.p_ne_m.x, fix.p_ne_m.y, fix.d_m);
            let g = self.origin.ned_to_geodetic(&p);
            out.rover.push(self.rover.fix_message(&RoverFix {
                t_s: fix.t_s,
                lat_deg: g.lat_rad.to_degrees(),
                lon_deg: g.lon_rad.to_degrees(),
                alt_m: g.alt_m,
                relative_alt_m: -fix.d_m,
                v_ned_mps: [fix.v_ne_mps.x, fix.v_ne_mps.y, 0.0],
                heading_rad: fix.heading_rad,
            }));
        }
        out.frame = self.frame_due(now);
        Ok(())
    }

    /// The frame whose time has come at `now` (late frames skipped), with its truth.
    fn frame_due(&mut self, now: f64) -> Option<FrameDue> {
        let cam = self.camera.as_mut()?;
        let frame_t = |k: u64| k as f64 / cam.fps_hz;
        if now + 1e-9 < frame_t(cam.next_frame) {
            return None;
        }
        while frame_t(cam.next_frame + 1) <= now + 1e-9 {
            cam.next_frame += 1;
        }
        let frame_id = cam.next_frame;
        cam.next_frame += 1;
        let (body, platform) = camera_poses(&self.world);
        let tag_visible = cam
            .probe
            .tag_corners_px(&body, &platform, &cam.scene)
            .iter()
            .any(|t| t.visible());
        if tag_visible && self.world.first_tag_visible_s().is_none() {
            self.world.note_first_tag_visible(now);
        }
        Some(FrameDue {
            frame_id,
            t_s: now,
            body,
            platform,
            tag_visible,
        })
    }
}

/// The world's attitude setpoint from the emulated autopilot's command.
pub fn to_world_setpoint(c: &AttitudeCommand) -> AttitudeSetpoint {
    AttitudeSetpoint {
        q_ned_frd: c.q_ned_frd,
        thrust_norm: c.thrust_norm,
        body_rates_frd_radps: c.body_rates_frd_radps,
        yaw_rate_ff_radps: c.yaw_rate_ff_radps,
    }
}

fn global_of(origin: &GeodeticOrigin, p_ned_m: &Vector3<f64>) -> GlobalPosition {
    let g = origin.ned_to_geodetic(p_ned_m);
    GlobalPosition {
        lat_deg: g.lat_rad.to_degrees(),
        lon_deg: g.lon_rad.to_degrees(),
        alt_m: g.alt_m,
    }
}

/// The world's truth as the autopilot's state (and its geodetic position through the scenario's
/// origin), before the estimator's errors.
pub fn truth_of(world: &World, origin: &GeodeticOrigin) -> VehicleTruth {
    let s = world.quad_state();
    let g = origin.ned_to_geodetic(&s.p_ned_m);
    VehicleTruth {
        p_ned_m: s.p_ned_m,
        v_ned_mps: s.v_ned_mps,
        q_ned_frd: s.q_ned_frd,
        omega_frd_radps: s.omega_frd_radps,
        in_contact: s.contact != ContactState::Airborne,
        global: Some(GlobalPosition {
            lat_deg: g.lat_rad.to_degrees(),
            lon_deg: g.lon_rad.to_degrees(),
            alt_m: g.alt_m,
        }),
        battery: world.battery(),
    }
}
