//! A few PX4 parameters over the MAVLink parameter protocol: PARAM_REQUEST_LIST,
//! PARAM_REQUEST_READ and PARAM_SET are answered with PARAM_VALUE. Like PX4, INT32 values are
//! sent bytewise in the float field (`f32::from_bits(i as u32)`).

use mavlink::dialects::common::{MavParamType, PARAM_VALUE_DATA};

use super::{OffboardLossAction, Px4Config};

/// The parameters served, in index order: name and type.
pub const PARAMS: [(&str, MavParamType); 9] = [
    ("COM_DISARM_LAND", MavParamType::MAV_PARAM_TYPE_REAL32),
    ("COM_DISARM_PRFLT", MavParamType::MAV_PARAM_TYPE_REAL32),
    ("COM_OBL_RC_ACT", MavParamType::MAV_PARAM_TYPE_INT32),
    ("COM_OF_LOSS_T", MavParamType::MAV_PARAM_TYPE_REAL32),
    ("MAV_SYS_ID", MavParamType::MAV_PARAM_TYPE_INT32),
    ("MIS_TAKEOFF_ALT", MavParamType::MAV_PARAM_TYPE_REAL32),
    ("MPC_LAND_SPEED", MavParamType::MAV_PARAM_TYPE_REAL32),
    ("MPC_THR_HOVER", MavParamType::MAV_PARAM_TYPE_REAL32),
    ("MPC_TKO_SPEED", MavParamType::MAV_PARAM_TYPE_REAL32),
];

/// PX4's COM_OBL_RC_ACT value for "Land".
const OBL_LAND: f64 = 4.0;
/// PX4's COM_OBL_RC_ACT value for "Hold".
const OBL_HOLD: f64 = 5.0;

/// The index of a parameter by name.
pub fn index_of(name: &str) -> Option<usize> {
    PARAMS.iter().position(|(n, _)| *n == name)
}

/// A parameter's value from the config.
pub fn get(cfg: &Px4Config, index: usize) -> Option<f64> {
    Some(match PARAMS.get(index)?.0 {
        "COM_DISARM_LAND" => cfg.disarm_land_s,
        "COM_DISARM_PRFLT" => cfg.disarm_preflight_s,
        "COM_OBL_RC_ACT" => match cfg.offboard_loss_action {
            OffboardLossAction::Hold => OBL_HOLD,
            OffboardLossAction::Land => OBL_LAND,
        },
        "COM_OF_LOSS_T" => cfg.offboard_loss_timeout_s,
        "MAV_SYS_ID" => f64::from(cfg.system_id),
        "MIS_TAKEOFF_ALT" => cfg.takeoff_alt_m,
        "MPC_LAND_SPEED" => cfg.land_speed_mps,
        "MPC_THR_HOVER" => cfg.hover_param_norm.unwrap_or(cfg.hover_thrust_norm),
        "MPC_TKO_SPEED" => cfg.takeoff_speed_mps,
        _ => return None,
    })
}

/// Sets a parameter; `false` (nothing changed) for a read-only one or a value the config
/// rejects. COM_OBL_RC_ACT 4 (Land) selects landing, any other value holding.
pub fn set(cfg: &mut Px4Config, index: usize, value: f64) -> bool {
    let Some((name, _)) = PARAMS.get(index) else {
        return false;
    };
    let mut c = *cfg;
    match *name {
        "COM_DISARM_LAND" => c.disarm_land_s = value,
        "COM_DISARM_PRFLT" => c.disarm_preflight_s = value,
        "COM_OBL_RC_ACT" => {
            c.offboard_loss_action = if (value - OBL_LAND).abs() < 0.5 {
                OffboardLossAction::Land
            } else {
                OffboardLossAction::Hold
            }
        }
        "COM_OF_LOSS_T" => c.offboard_loss_timeout_s = value,
        "MIS_TAKEOFF_ALT" => c.takeoff_alt_m = value,
        "MPC_LAND_SPEED" => c.land_speed_mps = value,
        "MPC_THR_HOVER" => c.hover_thrust_norm = value,
        "MPC_TKO_SPEED" => c.takeoff_speed_mps = value,
        _ => return false,
    }
    if c.validate().is_err() {
        return false;
    }
    *cfg = c;
    true
}

/// Decodes a PARAM_SET value of the given type (INT32 bytewise, as PX4).
pub fn decode_value(kind: MavParamType, raw: f32) -> f64 {
    match kind {
        MavParamType::MAV_PARAM_TYPE_INT32 => f64::from(raw.to_bits() as i32),
        _ => f64::from(raw),
    }
}

/// The PARAM_VALUE message of a parameter.
pub fn value_message(cfg: &Px4Config, index: usize) -> Option<PARAM_VALUE_DATA> {
    let (name, kind) = PARAMS.get(index)?;
    let v = get(cfg, index)?;
    let raw = match kind {
        MavParamType::MAV_PARAM_TYPE_INT32 => f32::from_bits((v.round() as i32) as u32),
        _ => v as f32,
    };
    let mut id = [0u8; 16];
    id[..name.len()].copy_from_slice(name.as_bytes());
    Some(PARAM_VALUE_DATA {
        param_value: raw,
        param_count: PARAMS.len() as u16,
        param_index: index as u16,
        param_id: id.into(),
        param_type: *kind,
    })
}
