//! The flight state machine (paper II-A) with failsafes.
//!
//! ```text
//!  StandBy --(hover reached and held, platform estimate available)--> Search
//!  StandBy --(above landing_min_height_m, tag bundle detected)--> Landing
//!  Search  --(tag bundle detected)--> Landing
//!  Landing --(no detection for lost_detection_timeout_s, paper 0.8 s, not counting the frames
//!           the view gate put out of view, up to lost_detection_out_of_view_timeout_s; in the
//!           camera's blind zone low over the deck lost_detection_blind_timeout_s)--> Search
//!  Landing --(distance to touchdown point and relative speed under thresholds)--> End
//!  any active state --(vehicle state stale, geofence)--> Failsafe
//!  Search/Landing   --(estimator diverged, platform measurements stale,
//!                      planner failing too long)--> Failsafe
//! ```
//! End and Failsafe are final: End stops the motors, Failsafe hands the vehicle back to the
//! autopilot (hold or land). Every transition is a pure function of the inputs, the time and the
//! machine's own timers, and carries its reason for the log.

use crate::estimation::PlatformState;
use crate::params::{FsmParams, Params};
use crate::planning::DeckBox;
use nalgebra::Vector3;
use serde::Serialize;
use std::fmt;

/// The FSM states.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FlightState {
    /// Take off and hover above the start point.
    StandBy,
    /// Fly to the predicted rendezvous with the ground vehicle.
    Search,
    /// Direct approach to the touchdown point.
    Landing,
    /// Landed: motors stopped.
    End,
    /// The app gave control back to the autopilot.
    Failsafe,
}

impl fmt::Display for FlightState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            Self::StandBy => "stand_by",
            Self::Search => "search",
            Self::Landing => "landing",
            Self::End => "end",
            Self::Failsafe => "failsafe",
        };
        f.write_str(s)
    }
}

/// Why a transition happened.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TransitionReason {
    /// Hover height reached and held.
    TakeoffComplete {
        /// Height above the start point, m.
        height_m: f64,
    },
    /// The camera detected the tag bundle.
    TagDetected {
        /// Time of the detection (exposure time), s.
        t_detection_s: f64,
    },
    /// No detection for longer than the timeout.
    DetectionLost {
        /// Age of the last detection, s.
        age_s: f64,
    },
    /// Low over the deck's safe box with a small relative speed.
    Touchdown {
        /// Distance to the touchdown point, m.
        distance_m: f64,
        /// Height of the centre of mass above the deck, m.
        height_m: f64,
        /// Relative speed to the platform, m/s.
        rel_speed_mps: f64,
    },
    /// Low over the deck and at rest relative to it for `fsm.contact_hold_s`: the feet are on
    /// the deck (a gust set it down before the End test passed), so stop flying against it.
    DeckContact {
        /// Estimated height of the centre of mass above the deck, m.
        height_m: f64,
        /// Horizontal distance to the touchdown point, m.
        distance_m: f64,
    },
    /// The autopilot's land detector reports the vehicle on the deck.
    AutopilotLanded {
        /// Horizontal distance to the touchdown point, m.
        distance_m: f64,
    },
    /// The vehicle state is older than the timeout (or never came).
    StateStale {
        /// Age of the newest state, s (infinite if none).
        age_s: f64,
    },
    /// The platform estimate's covariance exploded.
    EstimatorDiverged {
        /// Position 1-sigma, m.
        sigma_pos_m: f64,
    },
    /// No platform measurement (GPS or vision) for longer than the timeout.
    PlatformStale {
        /// Age of the newest platform measurement, s.
        age_s: f64,
    },
    /// No solved plan for longer than the timeout.
    PlannerFailing {
        /// Time without a solved plan, s.
        for_s: f64,
    },
    /// The vehicle left the geofence.
    Geofence {
        /// Horizontal distance from the local origin, m.
        horizontal_m: f64,
        /// Height above the local origin, m.
        height_m: f64,
    },
}

impl fmt::Display for TransitionReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::TakeoffComplete { height_m } => {
                write!(f, "take-off complete at {height_m:.2} m")
            }
            Self::TagDetected { t_detection_s } => {
                write!(f, "tag bundle detected (exposure at {t_detection_s:.3} s)")
            }
            Self::DetectionLost { age_s } => write!(f, "no detection for {age_s:.2} s"),
            Self::Touchdown {
                distance_m,
                height_m,
                rel_speed_mps,
            } => write!(
                f,
                "over the deck: {height_m:.3} m above it, {distance_m:.3} m from the touchdown \
                 point, relative speed {rel_speed_mps:.2} m/s"
            ),
            Self::DeckContact {
                height_m,
                distance_m,
            } => write!(
                f,
                "at rest on the deck: {height_m:.3} m above it, {distance_m:.3} m from the \
                 touchdown point"
            ),
            Self::AutopilotLanded { distance_m } => write!(
                f,
                "autopilot reports landed, {distance_m:.3} m from the touchdown point"
            ),
            Self::StateStale { age_s } => write!(f, "vehicle state stale for {age_s:.2} s"),
            Self::EstimatorDiverged { sigma_pos_m } => {
                write!(f, "platform estimate diverged (sigma {sigma_pos_m:.2} m)")
            }
            Self::PlatformStale { age_s } => {
                write!(f, "no platform measurement for {age_s:.2} s")
            }
            Self::PlannerFailing { for_s } => write!(f, "no solved plan for {for_s:.2} s"),
            Self::Geofence {
                horizontal_m,
                height_m,
            } => write!(
                f,
                "geofence: {horizontal_m:.1} m from origin, {height_m:.1} m high"
            ),
        }
    }
}

/// A state change.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Transition {
    /// Time of the change, s.
    pub t_s: f64,
    /// Previous state.
    pub from: FlightState,
    /// New state.
    pub to: FlightState,
    /// Why.
    pub reason: TransitionReason,
}

/// Vehicle state as the FSM needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleSnapshot {
    /// Time of validity, s.
    pub t_s: f64,
    /// Position, NED, m.
    pub p_ned_m: Vector3<f64>,
    /// Velocity, NED, m/s.
    pub v_ned_mps: Vector3<f64>,
    /// Tilt of the body z axis from vertical, rad.
    pub tilt_rad: f64,
}

/// Platform estimate as the FSM needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlatformSnapshot {
    /// Estimate at the current time.
    pub state: PlatformState,
    /// Validity time of the newest measurement received (fused or gated out), s.
    pub t_last_measurement_s: f64,
    /// Position 1-sigma of the estimate, m.
    pub sigma_pos_m: f64,
    /// The estimator reports divergence.
    pub diverged: bool,
}

/// Inputs of one FSM tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FsmInput {
    /// Newest vehicle state, if any.
    pub vehicle: Option<VehicleSnapshot>,
    /// The take-off point, NED, m (Stand By hovers above it).
    pub home_ned_m: Vector3<f64>,
    /// Platform estimate, if the EKF is initialised.
    pub platform: Option<PlatformSnapshot>,
    /// Exposure time of the newest tag-bundle detection, s.
    pub last_detection_s: Option<f64>,
    /// Of the time since that detection, how long the view gate put the tags out of the camera's
    /// view, s (frames it skipped: no evidence that the estimate is wrong).
    pub out_of_view_s: f64,
    /// The autopilot's land detector says the vehicle is on a surface (EXTENDED_SYS_STATE).
    pub autopilot_landed: bool,
    /// Time of the oldest replan of the current run of failed replans, s (None: the last replan
    /// succeeded, or none was asked yet). Replans are asked on new estimates, so a quiet period
    /// without replans is not a failure.
    pub plan_failing_since_s: Option<f64>,
}

/// Output of one FSM tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FsmOutput {
    /// State after this tick.
    pub state: FlightState,
    /// The transition taken in this tick, if any.
    pub transition: Option<Transition>,
}

/// Status for the log.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FsmStatus {
    /// Current state.
    pub state: FlightState,
    /// Time the current state was entered, s.
    pub entered_s: f64,
    /// Transitions so far.
    pub transitions: u32,
    /// Time of the first Search → Landing transition, s.
    pub first_landing_s: Option<f64>,
}

/// Errors building the FSM. None at present: its parameters' ranges are checked in one place,
/// [`Params::validate`](crate::params::Params::validate), before any constructor sees them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FsmError {}

/// The state machine.
#[derive(Debug, Clone)]
pub struct Fsm {
    p: FsmParams,
    deck_height_m: f64,
    deck_sigma_m: f64,
    landing_offset_behind_m: f64,
    landing_height_above_deck_m: f64,
    half_deck_m: f64,
    deck_box: DeckBox,
    state: FlightState,
    entered_s: f64,
    hover_since_s: Option<f64>,
    transitions: u32,
    first_landing_s: Option<f64>,
    /// Since when the vehicle has been low over the deck and at rest relative to it.
    contact_since_s: Option<f64>,
}

impl Fsm {
    /// Builds the FSM in Stand By from validated params ([`Params::validate`]).
    pub fn new(params: &Params) -> Result<Self, FsmError> {
        let p = params.fsm.clone();
        Ok(Self {
            p,
            deck_height_m: params.platform.deck_height_m,
            deck_sigma_m: params.platform.deck_height_prior_sigma_m,
            landing_offset_behind_m: params.planner.landing_offset_behind_m,
            landing_height_above_deck_m: params.planner.landing_height_above_deck_m,
            half_deck_m: 0.5
                * params
                    .platform
                    .deck_length_m
                    .min(params.platform.deck_width_m),
            deck_box: DeckBox::new(params),
            state: FlightState::StandBy,
            entered_s: f64::NAN,
            hover_since_s: None,
            transitions: 0,
            first_landing_s: None,
            contact_since_s: None,
        })
    }

    /// Back to Stand By with no history.
    pub fn reset(&mut self) {
        self.state = FlightState::StandBy;
        self.entered_s = f64::NAN;
        self.hover_since_s = None;
        self.transitions = 0;
        self.first_landing_s = None;
        self.contact_since_s = None;
    }

    /// Current state.
    pub fn state(&self) -> FlightState {
        self.state
    }

    /// Status for the log.
    pub fn status(&self) -> FsmStatus {
        FsmStatus {
            state: self.state,
            entered_s: self.entered_s,
            transitions: self.transitions,
            first_landing_s: self.first_landing_s,
        }
    }

    /// The deck height above the local origin the touchdown point is at (measured in flight:
    /// [`crate::estimation::DeckHeight`]), m.
    pub fn set_deck_height(&mut self, deck_height_m: f64) {
        self.deck_height_m = deck_height_m;
    }

    /// The standard deviation of that height now, m (the deck-contact test widens by it).
    pub fn set_deck_sigma(&mut self, deck_sigma_m: f64) {
        self.deck_sigma_m = deck_sigma_m;
    }

    /// Touchdown point for a platform state: P − offset · heading, at the landing height above
    /// the deck (the centre of mass with the gear on the deck), NED.
    pub fn touchdown_point_ned_m(&self, platform: &PlatformState) -> Vector3<f64> {
        let p = platform.p_ne_m - platform.heading_unit() * self.landing_offset_behind_m;
        Vector3::new(
            p.x,
            p.y,
            -(self.deck_height_m + self.landing_height_above_deck_m),
        )
    }

    /// Failsafe reason for the current inputs, if any.
    fn failsafe(&self, now_s: f64, input: &FsmInput) -> Option<TransitionReason> {
        let age = input.vehicle.map_or(f64::INFINITY, |v| now_s - v.t_s);
        if !(age <= self.p.state_stale_timeout_s) {
            return Some(TransitionReason::StateStale { age_s: age });
        }
        let v = input.vehicle?;
        let horizontal_m = v.p_ned_m.xy().norm();
        let height_m = -v.p_ned_m.z;
        if horizontal_m > self.p.geofence_radius_m || height_m > self.p.geofence_max_height_m {
            return Some(TransitionReason::Geofence {
                horizontal_m,
                height_m,
            });
        }
        if matches!(self.state, FlightState::Search | FlightState::Landing) {
            match input.platform {
                None => {
                    return Some(TransitionReason::PlatformStale {
                        age_s: f64::INFINITY,
                    })
                }
                Some(pf) => {
                    if pf.diverged || !(pf.sigma_pos_m.is_finite()) {
                        return Some(TransitionReason::EstimatorDiverged {
                            sigma_pos_m: pf.sigma_pos_m,
                        });
                    }
                    let age = now_s - pf.t_last_measurement_s;
                    if !(age <= self.p.platform_stale_timeout_s) {
                        return Some(TransitionReason::PlatformStale { age_s: age });
                    }
                }
            }
            if let Some(since) = input.plan_failing_since_s {
                let for_s = now_s - since;
                if for_s > self.p.planner_fail_timeout_s {
                    return Some(TransitionReason::PlannerFailing { for_s });
                }
            }
        }
        None
    }

    /// One tick: evaluates the failsafes, then the transition out of the current state.
    pub fn update(&mut self, now_s: f64, input: &FsmInput) -> FsmOutput {
        if self.entered_s.is_nan() {
            self.entered_s = now_s;
        }
        if matches!(self.state, FlightState::End | FlightState::Failsafe) {
            return FsmOutput {
                state: self.state,
                transition: None,
            };
        }
        let next = if let Some(reason) = self.failsafe(now_s, input) {
            Some((FlightState::Failsafe, reason))
        } else {
            self.nominal(now_s, input)
        };
        let transition = next.map(|(to, reason)| {
            let t = Transition {
                t_s: now_s,
                from: self.state,
                to,
                reason,
            };
            if to == FlightState::Landing && self.first_landing_s.is_none() {
                self.first_landing_s = Some(now_s);
            }
            self.state = to;
            self.entered_s = now_s;
            self.transitions += 1;
            self.hover_since_s = None;
            t
        });
        FsmOutput {
            state: self.state,
            transition,
        }
    }

    fn nominal(&mut self, now_s: f64, input: &FsmInput) -> Option<(FlightState, TransitionReason)> {
        let v = input.vehicle?;
        match self.state {
            FlightState::StandBy => {
                let height_m = input.home_ned_m.z - v.p_ned_m.z;
                // The tag already in view and high enough: straight to Landing (no hover, no
                // Search).
                if height_m >= self.p.landing_min_height_m {
                    if let Some(t) = input
                        .last_detection_s
                        .filter(|t| now_s - t <= self.p.lost_detection_timeout_s)
                    {
                        return Some((
                            FlightState::Landing,
                            TransitionReason::TagDetected { t_detection_s: t },
                        ));
                    }
                }
                if (height_m - self.p.takeoff_height_m).abs() <= self.p.takeoff_tolerance_m {
                    let since = *self.hover_since_s.get_or_insert(now_s);
                    if now_s - since >= self.p.standby_hold_s && input.platform.is_some() {
                        return Some((
                            FlightState::Search,
                            TransitionReason::TakeoffComplete { height_m },
                        ));
                    }
                } else {
                    self.hover_since_s = None;
                }
                None
            }
            FlightState::Search => {
                let t = input.last_detection_s?;
                let fresh = now_s - t <= self.p.lost_detection_timeout_s;
                fresh.then_some((
                    FlightState::Landing,
                    TransitionReason::TagDetected { t_detection_s: t },
                ))
            }
            FlightState::Landing => {
                let age_s = input.last_detection_s.map_or(f64::INFINITY, |t| now_s - t);
                let target = input
                    .platform
                    .map(|pf| self.touchdown_point_ned_m(&pf.state));
                let horizontal_m = target.map_or(f64::INFINITY, |t| (v.p_ned_m - t).xy().norm());
                let height_m = -v.p_ned_m.z - self.deck_height_m;
                // Low over the deck a forward camera cannot see the tags: the blind zone waits
                // longer before giving the landing up.
                let blind = horizontal_m <= self.p.blind_zone_radius_m
                    && height_m <= self.p.blind_zone_height_m;
                // Elsewhere only the time the tags could have been seen counts against the
                // paper's timeout (a frame tilted away from the deck in a hard acceleration is
                // no evidence of a lost track), up to a longer bound on the whole age. (min and
                // max, not clamp: a detection stamped after `now` gives a negative age.)
                let lost = if blind {
                    age_s > self.p.lost_detection_blind_timeout_s
                } else {
                    age_s - input.out_of_view_s.min(age_s).max(0.0)
                        > self.p.lost_detection_timeout_s
                        || age_s > self.p.lost_detection_out_of_view_timeout_s
                };
                if lost {
                    return Some((
                        FlightState::Search,
                        TransitionReason::DetectionLost { age_s },
                    ));
                }
                let (pf, target) = (input.platform?, target?);
                // On the deck already (the land detector fired): stop, wherever on the deck.
                if input.autopilot_landed && horizontal_m <= self.half_deck_m {
                    return Some((
                        FlightState::End,
                        TransitionReason::AutopilotLanded {
                            distance_m: horizontal_m,
                        },
                    ));
                }
                let distance_m = (v.p_ned_m - target).norm();
                let v_pf = pf.state.v_ne_mps();
                let v_rel = v.v_ned_mps - Vector3::new(v_pf.x, v_pf.y, 0.0);
                let rel_speed_mps = v_rel.norm();
                // Set down on the deck by the wind before the End test passed (outside the safe
                // box, say): at rest relative to it, low, level, within the deck. A controller
                // that keeps flying against the deck bounces off or tips the frame over. Level:
                // a frame held still low over the deck by its tilt against the blower wind (at
                // the deck guard's height, say) is flying, and cutting it there drops it behind
                // the deck (moving tuning seeds 200..400: 6 of 10 losses).
                // "Low" is as far as the deck height is known: since the tags were last seen
                // the autopilot's height drifts (PX4 SIH's EKF2: 0.1 m in a second), so the
                // window widens by `contact_height_margin_sigma` of the deck height's sigma, up
                // to the blind zone's height.
                let contact_window_m = (self.p.contact_max_height_m
                    + self.p.contact_height_margin_sigma * self.deck_sigma_m.max(0.0))
                .min(self.p.blind_zone_height_m.max(self.p.contact_max_height_m));
                let resting = self.p.contact_hold_s > 0.0
                    && height_m <= contact_window_m
                    && rel_speed_mps <= self.p.contact_max_speed_mps
                    && v.tilt_rad <= self.p.contact_max_tilt_rad
                    && horizontal_m <= self.half_deck_m;
                if resting {
                    let since = *self.contact_since_s.get_or_insert(now_s);
                    if now_s - since >= self.p.contact_hold_s {
                        return Some((
                            FlightState::End,
                            TransitionReason::DeckContact {
                                height_m,
                                distance_m: horizontal_m,
                            },
                        ));
                    }
                } else {
                    self.contact_since_s = None;
                }
                // Where the feet will meet the deck: the drop carries the relative velocity.
                let contact = v.p_ned_m + v_rel * self.p.end_lookahead_s;
                // Low over the safe box (every foot on the deck, the rotors clear of the plate),
                // slow, and level enough: never cut the motors while tilted (the frame would
                // land on its side).
                (height_m <= self.p.end_max_height_m
                    && self.deck_box.contains(&pf.state, &v.p_ned_m)
                    && self.deck_box.contains(&pf.state, &contact)
                    && rel_speed_mps <= self.p.end_rel_speed_mps
                    && v.tilt_rad <= self.p.end_max_tilt_rad)
                    .then_some((
                        FlightState::End,
                        TransitionReason::Touchdown {
                            distance_m,
                            height_m,
                            rel_speed_mps,
                        },
                    ))
            }
            FlightState::End | FlightState::Failsafe => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    fn params() -> Params {
        Params::defaults().unwrap()
    }

    fn platform(t_meas: f64) -> PlatformSnapshot {
        PlatformSnapshot {
            state: PlatformState {
                p_ne_m: Vector2::new(5.0, 0.0),
                speed_mps: 1.0,
                heading_rad: 0.0,
                yaw_rate_radps: 0.0,
            },
            t_last_measurement_s: t_meas,
            sigma_pos_m: 0.2,
            diverged: false,
        }
    }

    fn hovering(t: f64, height: f64) -> FsmInput {
        FsmInput {
            vehicle: Some(VehicleSnapshot {
                t_s: t,
                p_ned_m: Vector3::new(0.0, 0.0, -height),
                v_ned_mps: Vector3::zeros(),
                tilt_rad: 0.0,
            }),
            home_ned_m: Vector3::zeros(),
            platform: Some(platform(t)),
            last_detection_s: None,
            out_of_view_s: 0.0,
            autopilot_landed: false,
            plan_failing_since_s: None,
        }
    }

    /// A fresh FSM on `p` driven into Landing through the nominal path; returns it and the time.
    fn landing_with(p: &Params) -> (Fsm, f64) {
        let mut f = Fsm::new(p).unwrap();
        let h = p.fsm.takeoff_height_m;
        let mut t = 0.0;
        while f.state() == FlightState::StandBy {
            f.update(t, &hovering(t, h));
            t += 0.1;
        }
        let mut i = hovering(t, h);
        i.last_detection_s = Some(t);
        f.update(t, &i);
        assert_eq!(f.state(), FlightState::Landing);
        (f, t)
    }

    /// Drives a fresh FSM into `target` through the nominal path; returns it and the time.
    fn fsm_in(target: FlightState) -> (Fsm, f64) {
        let p = params();
        let mut f = Fsm::new(&p).unwrap();
        let h = p.fsm.takeoff_height_m;
        let mut t = 0.0;
        while f.state() == FlightState::StandBy {
            f.update(t, &hovering(t, h));
            t += 0.1;
            assert!(t < 10.0);
        }
        if target == FlightState::Landing {
            let mut i = hovering(t, h);
            i.last_detection_s = Some(t);
            f.update(t, &i);
        }
        assert_eq!(f.state(), target);
        (f, t)
    }

    #[test]
    fn given_hover_held_with_platform_then_standby_to_search_with_reason() {
        let p = params();
        let mut f = Fsm::new(&p).unwrap();
        let h = p.fsm.takeoff_height_m;
        // Below the height: stays.
        assert!(f.update(0.0, &hovering(0.0, 0.2)).transition.is_none());
        // At the height, not yet held long enough.
        assert!(f.update(0.1, &hovering(0.1, h)).transition.is_none());
        let t_hold = 0.1 + p.fsm.standby_hold_s;
        assert!(f
            .update(t_hold - 0.01, &hovering(t_hold - 0.01, h))
            .transition
            .is_none());
        let out = f.update(t_hold, &hovering(t_hold, h));
        let tr = out.transition.unwrap();
        assert_eq!(
            (tr.from, tr.to),
            (FlightState::StandBy, FlightState::Search)
        );
        assert!(matches!(
            tr.reason,
            TransitionReason::TakeoffComplete { .. }
        ));
        assert!(tr.reason.to_string().contains("take-off complete"));
    }

    #[test]
    fn given_tag_in_view_at_takeoff_height_then_standby_to_landing_without_hover() {
        // Given a fresh detection while climbing
        let p = params();
        let mut f = Fsm::new(&p).unwrap();
        let mut low = hovering(0.0, 0.3);
        low.last_detection_s = Some(0.0);
        // When still below the minimum height, then it keeps climbing
        assert!(f.update(0.0, &low).transition.is_none());
        // When the height is reached with the detection still fresh
        let mut at = hovering(0.2, p.fsm.takeoff_height_m);
        at.last_detection_s = Some(0.1);
        let tr = f.update(0.2, &at).transition.unwrap();
        // Then it goes straight to Landing, with the detection as the reason
        assert_eq!(
            (tr.from, tr.to),
            (FlightState::StandBy, FlightState::Landing)
        );
        assert!(matches!(tr.reason, TransitionReason::TagDetected { .. }));
    }

    #[test]
    fn given_no_platform_estimate_then_standby_waits() {
        let p = params();
        let mut f = Fsm::new(&p).unwrap();
        for i in 0..50 {
            let t = i as f64 * 0.1;
            let mut inp = hovering(t, p.fsm.takeoff_height_m);
            inp.platform = None;
            f.update(t, &inp);
        }
        assert_eq!(f.state(), FlightState::StandBy);
    }

    #[test]
    fn given_detection_then_search_to_landing() {
        let (mut f, t) = fsm_in(FlightState::Search);
        let mut i = hovering(t, 1.0);
        // An old detection (older than the timeout) does not count.
        i.last_detection_s = Some(t - 1.0);
        assert!(f.update(t, &i).transition.is_none());
        i.last_detection_s = Some(t - 0.05);
        let tr = f.update(t, &i).transition.unwrap();
        assert_eq!(tr.to, FlightState::Landing);
        assert_eq!(f.status().first_landing_s, Some(t));
    }

    #[test]
    fn given_no_detection_for_0_8_s_then_landing_to_search() {
        let (mut f, t0) = fsm_in(FlightState::Landing);
        let mut i = hovering(t0 + 0.79, 1.0);
        i.last_detection_s = Some(t0);
        assert!(f.update(t0 + 0.79, &i).transition.is_none());
        let mut i = hovering(t0 + 0.81, 1.0);
        i.last_detection_s = Some(t0);
        let tr = f.update(t0 + 0.81, &i).transition.unwrap();
        assert_eq!(
            (tr.from, tr.to),
            (FlightState::Landing, FlightState::Search)
        );
        assert!(matches!(tr.reason, TransitionReason::DetectionLost { age_s } if age_s > 0.8));
    }

    #[test]
    fn given_the_tags_out_of_view_when_detection_is_lost_then_only_the_time_in_view_counts() {
        // Given an out-of-view bound longer than the paper's 0.8 s: a fresh Landing at t0,
        // stepped once at t0 + t with the detection at t0 + t_det and `out_of_view_s` excused
        let mut p = params();
        p.fsm.lost_detection_out_of_view_timeout_s = 2.0;
        let step = |p: &Params, t: f64, t_det: f64, out_of_view_s: f64| {
            let (mut f, t0) = landing_with(p);
            let mut i = hovering(t0 + t, 1.0);
            i.last_detection_s = Some(t0 + t_det);
            i.out_of_view_s = out_of_view_s;
            f.update(t0 + t, &i).transition
        };
        // When the detection is 1.5 s old, 0.8 s of it with the tags out of view: Landing goes on
        assert!(step(&p, 1.5, 0.0, 0.8).is_none());
        // ... but 0.81 s of it in view: Search
        assert_eq!(step(&p, 1.5, 0.0, 0.69).unwrap().to, FlightState::Search);
        // Then with the tags out of view the whole time, the bound on the age ends it
        assert!(step(&p, 1.99, 0.0, 1.99).is_none());
        let tr = step(&p, 2.01, 0.0, 2.01).unwrap();
        assert!(matches!(tr.reason, TransitionReason::DetectionLost { age_s } if age_s > 2.0));
        // A detection stamped after now (a clock step) leaves Landing as it is, without a panic
        assert!(step(&p, 0.1, 0.3, 0.05).is_none());
        // And with the bound at the paper's 0.8 s, the view does not matter
        let mut p = params();
        p.fsm.lost_detection_out_of_view_timeout_s = p.fsm.lost_detection_timeout_s;
        assert_eq!(step(&p, 0.81, 0.0, 0.81).unwrap().to, FlightState::Search);
    }

    #[test]
    fn given_the_blind_zone_over_the_deck_when_detection_is_lost_then_landing_waits_longer() {
        // Given a blind timeout longer than the paper's 0.8 s
        let mut p = params();
        p.fsm.lost_detection_blind_timeout_s = 1.6;
        let (mut f, t0) = landing_with(&p);
        // The vehicle low over the touchdown point, but too high for End (blind zone: 0.25 m)
        let pf = platform(t0);
        let target = f.touchdown_point_ned_m(&pf.state);
        let at = |t: f64, height_m: f64, behind_m: f64| {
            let mut i = hovering(t, 0.0);
            i.last_detection_s = Some(t0);
            i.vehicle = Some(VehicleSnapshot {
                t_s: t,
                p_ned_m: Vector3::new(
                    target.x - behind_m,
                    target.y,
                    -(p.platform.deck_height_m + height_m),
                ),
                v_ned_mps: Vector3::new(1.0, 0.0, 0.0),
                tilt_rad: 0.0,
            });
            i
        };
        // When no detection for 1.2 s in the blind zone: Landing goes on
        assert!(f
            .update(t0 + 1.2, &at(t0 + 1.2, 0.2, 0.0))
            .transition
            .is_none());
        assert_eq!(f.state(), FlightState::Landing);
        // Then past 1.6 s it gives up
        let tr = f
            .update(t0 + 1.61, &at(t0 + 1.61, 0.2, 0.0))
            .transition
            .unwrap();
        assert_eq!(
            (tr.from, tr.to),
            (FlightState::Landing, FlightState::Search)
        );
        // And outside the zone (0.5 m behind the touchdown point, or 0.4 m up) the paper's 0.8 s holds
        for (height_m, behind_m) in [(0.2, 0.5), (0.4, 0.0)] {
            let (mut f, t) = landing_with(&p);
            let mut late = at(t + 0.81, height_m, behind_m);
            late.last_detection_s = Some(t);
            let tr = f.update(t + 0.81, &late).transition.unwrap();
            assert_eq!(
                tr.to,
                FlightState::Search,
                "{height_m} m up, {behind_m} m behind"
            );
        }
    }

    #[test]
    fn given_rest_on_the_deck_outside_the_safe_box_when_held_then_landing_to_end() {
        // Given deck-contact detection on (0.15 s) and a vehicle in Landing
        let mut p = params();
        p.fsm.contact_hold_s = 0.15;
        let (mut f, t) = landing_with(&p);
        let pf = platform(t);
        let target = f.touchdown_point_ned_m(&pf.state);
        // 0.17 m behind the touchdown point: outside the safe box (its rear 0.15 m inside the
        // deck's edge), on the deck; feet down: the centre of mass 0.05 m above it
        let behind_m = 0.17;
        assert!(p.platform.deck_length_m - p.planner.landing_offset_behind_m - behind_m > 0.08);
        let resting = |t: f64, v_rel_mps: f64| {
            let mut i = hovering(t, 0.0);
            i.last_detection_s = Some(t);
            i.vehicle = Some(VehicleSnapshot {
                t_s: t,
                p_ned_m: Vector3::new(
                    target.x - behind_m,
                    target.y,
                    -(p.platform.deck_height_m + 0.05),
                ),
                // the platform's 1 m/s north, plus the relative speed
                v_ned_mps: Vector3::new(1.0 + v_rel_mps, 0.0, 0.0),
                tilt_rad: 0.0,
            });
            i
        };
        // When it slides at 0.3 m/s relative to the deck: no End (not at rest)
        for k in 0..30 {
            let tk = t + 0.01 * f64::from(k);
            assert!(f.update(tk, &resting(tk, 0.3)).transition.is_none());
        }
        // Then at rest, End only once it has held 0.15 s
        let t1 = t + 0.3;
        assert!(f.update(t1, &resting(t1, 0.0)).transition.is_none());
        assert!(f
            .update(t1 + 0.14, &resting(t1 + 0.14, 0.0))
            .transition
            .is_none());
        let tr = f
            .update(t1 + 0.16, &resting(t1 + 0.16, 0.0))
            .transition
            .unwrap();
        assert_eq!((tr.from, tr.to), (FlightState::Landing, FlightState::End));
        assert!(matches!(tr.reason, TransitionReason::DeckContact { .. }));
    }

    #[test]
    fn given_a_frame_held_still_low_by_its_tilt_when_held_then_no_deck_contact() {
        // Given deck-contact detection on (0.15 s) and a vehicle in Landing, at rest relative
        // to the platform 0.1 m above the deck on the touchdown point (in the contact window)
        let mut p = params();
        p.fsm.contact_hold_s = 0.15;
        let run = |tilt_deg: f64| {
            let (mut f, t) = landing_with(&p);
            let target = f.touchdown_point_ned_m(&platform(t).state);
            let mut end = None;
            for k in 0..40 {
                let tk = t + 0.01 * f64::from(k);
                let mut i = hovering(tk, 0.0);
                i.last_detection_s = Some(tk);
                i.vehicle = Some(VehicleSnapshot {
                    t_s: tk,
                    // 0.1 m behind the touchdown point: outside the End test's safe box
                    p_ned_m: Vector3::new(
                        target.x - 0.14,
                        target.y,
                        -(p.platform.deck_height_m + 0.1),
                    ),
                    v_ned_mps: Vector3::new(1.0, 0.0, 0.0),
                    tilt_rad: tilt_deg.to_radians(),
                });
                end = end.or(f.update(tk, &i).transition);
            }
            end
        };
        // When it is tilted 15 deg (leaning on the blower wind: flying): no End
        assert!(run(15.0).is_none());
        // When it is level (within the autopilot's 2 deg attitude error): deck contact, End
        let tr = run(2.0).expect("End");
        assert!(matches!(tr.reason, TransitionReason::DeckContact { .. }));
    }

    #[test]
    fn given_the_deck_height_drifted_since_the_tags_when_at_rest_then_the_contact_window_widens() {
        // Given deck-contact detection on (0.15 s) and a vehicle at rest on the deck, which the
        // autopilot's height, drifted since the tags were last seen, puts 0.2 m above it
        let mut p = params();
        p.fsm.contact_hold_s = 0.15;
        let run = |deck_sigma_m: f64| {
            let (mut f, t) = landing_with(&p);
            f.set_deck_sigma(deck_sigma_m);
            let target = f.touchdown_point_ned_m(&platform(t).state);
            let mut end = None;
            for k in 0..30 {
                let tk = t + 0.01 * f64::from(k);
                let mut i = hovering(tk, 0.0);
                i.last_detection_s = Some(tk);
                i.vehicle = Some(VehicleSnapshot {
                    t_s: tk,
                    p_ned_m: Vector3::new(target.x, target.y, -(p.platform.deck_height_m + 0.2)),
                    v_ned_mps: Vector3::new(1.0, 0.0, 0.0),
                    tilt_rad: 0.0,
                });
                end = end.or(f.update(tk, &i).transition);
            }
            end
        };
        // When the deck height is known to 1 cm (the tags in view): no contact at 0.2 m
        assert!(run(0.01).is_none());
        // When it is known to 0.1 m only (a second without tags at 0.1 m/sqrt(s)): the window
        // is 0.12 + 2 x 0.1 m, capped at the blind zone's 0.25 m: contact, End
        let tr = run(0.1).expect("End");
        assert!(matches!(tr.reason, TransitionReason::DeckContact { .. }));
    }

    #[test]
    fn given_at_touchdown_point_slow_then_landing_to_end_and_end_is_final() {
        let (mut f, t) = fsm_in(FlightState::Landing);
        let pf = platform(t);
        let target = f.touchdown_point_ned_m(&pf.state);
        let mut i = hovering(t, 1.0);
        i.last_detection_s = Some(t);
        // Close but too fast relative to the platform: no End.
        i.vehicle = Some(VehicleSnapshot {
            t_s: t,
            p_ned_m: target + Vector3::new(0.02, 0.0, 0.0),
            v_ned_mps: Vector3::new(2.5, 0.0, 0.0),
            tilt_rad: 0.0,
        });
        assert!(f.update(t, &i).transition.is_none());
        // Matching the platform's 1 m/s: End.
        i.vehicle = Some(VehicleSnapshot {
            t_s: t,
            p_ned_m: target + Vector3::new(0.02, 0.0, 0.0),
            v_ned_mps: Vector3::new(1.2, 0.0, 0.1),
            tilt_rad: 0.3,
        });
        // Slow and close but tilted 17 deg: no End yet.
        assert!(f.update(t, &i).transition.is_none());
        i.vehicle = Some(VehicleSnapshot {
            t_s: t,
            p_ned_m: target + Vector3::new(0.02, 0.0, 0.0),
            v_ned_mps: Vector3::new(1.2, 0.0, 0.1),
            tilt_rad: 0.05,
        });
        let tr = f.update(t, &i).transition.unwrap();
        assert_eq!(tr.to, FlightState::End);
        assert!(matches!(tr.reason, TransitionReason::Touchdown { .. }));
        // Final: stale inputs do not move it.
        let out = f.update(t + 100.0, &i);
        assert_eq!(out.state, FlightState::End);
        assert!(out.transition.is_none());
    }

    #[test]
    fn given_low_and_slow_but_outside_the_safe_box_then_no_end_until_inside() {
        let p = params();
        let (mut f, t) = fsm_in(FlightState::Landing);
        let mut i = hovering(t, 1.0);
        i.last_detection_s = Some(t);
        let deck_z = -p.platform.deck_height_m;
        let at = |x_plat: f64, y_plat: f64, v_x: f64| VehicleSnapshot {
            t_s: t,
            // Heading north from P (5, 0): platform x is north, y east.
            p_ned_m: Vector3::new(5.0 + x_plat, y_plat, deck_z - 0.07),
            v_ned_mps: Vector3::new(v_x, 0.0, 0.0),
            tilt_rad: 0.05,
        };
        let rear = -(p.platform.deck_length_m - p.planner.deck_guard_margin_m);
        // Given 7 cm above the deck and matching the platform's speed, when 2 cm behind the
        // box's rear edge (the feet would overhang the deck's edge), then no End.
        i.vehicle = Some(at(rear - 0.02, 0.0, 1.0));
        assert!(f.update(t, &i).transition.is_none());
        // Inside the box but drifting back at 0.4 m/s relative: the drop would carry it out.
        i.vehicle = Some(at(rear + 0.03, 0.0, 0.6));
        assert!(f.update(t, &i).transition.is_none());
        // Beside the box.
        let side = 0.5 * p.platform.deck_width_m - p.planner.deck_guard_margin_m;
        i.vehicle = Some(at(-p.planner.landing_offset_behind_m, side + 0.02, 1.0));
        assert!(f.update(t, &i).transition.is_none());
        // Too high over the box.
        let mut high = at(-p.planner.landing_offset_behind_m, 0.0, 1.0);
        high.p_ned_m.z = deck_z - p.fsm.end_max_height_m - 0.01;
        i.vehicle = Some(high);
        assert!(f.update(t, &i).transition.is_none());
        // Then inside, low and slow: End, with the height in the reason.
        i.vehicle = Some(at(rear + 0.03, 0.0, 1.0));
        let tr = f.update(t, &i).transition.unwrap();
        assert_eq!(tr.to, FlightState::End);
        match tr.reason {
            TransitionReason::Touchdown { height_m, .. } => {
                assert!((height_m - 0.07).abs() < 1e-9, "{height_m}")
            }
            r => panic!("{r:?}"),
        }
    }

    #[test]
    fn given_autopilot_landed_on_deck_then_landing_to_end() {
        let (mut f, t) = fsm_in(FlightState::Landing);
        let pf = platform(t);
        let target = f.touchdown_point_ned_m(&pf.state);
        let mut i = hovering(t, 1.0);
        i.last_detection_s = Some(t);
        i.vehicle = Some(VehicleSnapshot {
            t_s: t,
            p_ned_m: target + Vector3::new(0.2, 0.0, -0.05),
            v_ned_mps: Vector3::new(1.0, 0.0, 0.0),
            tilt_rad: 0.0,
        });
        // 0.2 m off: not at the touchdown point, and not landed: no End.
        assert!(f.update(t, &i).transition.is_none());
        i.autopilot_landed = true;
        let tr = f.update(t, &i).transition.unwrap();
        assert_eq!(tr.to, FlightState::End);
        assert!(matches!(
            tr.reason,
            TransitionReason::AutopilotLanded { .. }
        ));
    }

    #[test]
    fn given_stale_vehicle_state_then_failsafe_from_any_active_state() {
        for s in [
            FlightState::StandBy,
            FlightState::Search,
            FlightState::Landing,
        ] {
            let (mut f, t) = if s == FlightState::StandBy {
                (Fsm::new(&params()).unwrap(), 0.0)
            } else {
                fsm_in(s)
            };
            let mut i = hovering(t, 1.0);
            i.last_detection_s = Some(t + 0.6);
            let tr = f.update(t + 0.6, &i).transition.unwrap();
            assert_eq!((tr.from, tr.to), (s, FlightState::Failsafe));
            assert!(matches!(tr.reason, TransitionReason::StateStale { age_s } if age_s > 0.5));
        }
        // No state at all.
        let mut f = Fsm::new(&params()).unwrap();
        let mut i = hovering(0.0, 0.0);
        i.vehicle = None;
        assert_eq!(f.update(0.0, &i).state, FlightState::Failsafe);
    }

    #[test]
    fn given_estimator_diverged_then_failsafe_in_search() {
        let (mut f, t) = fsm_in(FlightState::Search);
        let mut i = hovering(t, 1.0);
        i.platform = Some(PlatformSnapshot {
            diverged: true,
            sigma_pos_m: 7.0,
            ..platform(t)
        });
        let tr = f.update(t, &i).transition.unwrap();
        assert!(matches!(
            tr.reason,
            TransitionReason::EstimatorDiverged { .. }
        ));
    }

    #[test]
    fn given_platform_measurements_stale_then_failsafe() {
        let (mut f, t) = fsm_in(FlightState::Search);
        let mut i = hovering(t + 3.5, 1.0);
        i.platform = Some(platform(t));
        let tr = f.update(t + 3.5, &i).transition.unwrap();
        assert!(matches!(tr.reason, TransitionReason::PlatformStale { age_s } if age_s > 3.0));
    }

    #[test]
    fn given_planner_failing_too_long_then_failsafe() {
        let (mut f, t) = fsm_in(FlightState::Landing);
        // A quiet planner (no replan asked) is healthy.
        let mut i = hovering(t + 0.7, 1.0);
        i.last_detection_s = Some(t + 0.7);
        assert!(f.update(t + 0.7, &i).transition.is_none());
        let mut i = hovering(t + 0.75, 1.0);
        i.last_detection_s = Some(t + 0.75);
        i.plan_failing_since_s = Some(t + 0.3);
        assert!(f.update(t + 0.75, &i).transition.is_none());
        let t = t + 0.25;
        let mut i = hovering(t + 0.6, 1.0);
        i.last_detection_s = Some(t + 0.6);
        i.plan_failing_since_s = Some(t + 0.05);
        let tr = f.update(t + 0.6, &i).transition.unwrap();
        assert!(matches!(tr.reason, TransitionReason::PlannerFailing { for_s } if for_s > 0.5));
    }

    #[test]
    fn given_outside_geofence_then_failsafe() {
        let p = params();
        let mut f = Fsm::new(&p).unwrap();
        let mut i = hovering(0.0, p.fsm.geofence_max_height_m + 0.5);
        let tr = f.update(0.0, &i).transition.unwrap();
        assert!(matches!(tr.reason, TransitionReason::Geofence { .. }));
        let mut f = Fsm::new(&p).unwrap();
        i = hovering(0.0, 1.0);
        if let Some(v) = i.vehicle.as_mut() {
            v.p_ned_m.x = p.fsm.geofence_radius_m + 1.0;
        }
        assert!(matches!(
            f.update(0.0, &i).transition.unwrap().reason,
            TransitionReason::Geofence { .. }
        ));
    }
}
