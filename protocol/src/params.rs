//! The controller's console parameters (SET_PARAM / GET_PARAM): ids, names, units and ranges,
//! so that a console can name them and say why a value was refused. The controller checks
//! every value itself; `firmware/src/cycle.rs` tests that it accepts exactly these ranges.

crate::code_enum! {
    /// The parameters settable from the console, by wire id: the controller's view of
    /// [`PARAMS`].
    Param: u16 {
        /// 1: control dead band in x/y, whole pixels (1..=500).
        DeadBandPx = 1,
        /// 2: control dead band in disparity, 1/16 px (8..=1600).
        DeadBandDisp = 2,
        /// 3: minimum move speed, per mille (1..=max speed).
        MinSpeed = 3,
        /// 4: maximum move speed, per mille (min speed..=1000).
        MaxSpeed = 4,
        /// 5: view mode, 0 attractor, 1 fixed target, 2 teach by showing (only while disarmed).
        Mode = 5,
        /// 6: consecutive consistent frames to resume tracking (1..=60, only while disarmed).
        ResumeFrames = 6,
        /// 7: maximum continuous move time, ms (100..=30000, only while disarmed).
        MaxMoveMs = 7,
    }
}

/// One settable parameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParamInfo {
    /// The id on the wire.
    pub id: u16,
    /// Its name (the console accepts it in place of the id).
    pub name: &'static str,
    /// The unit of the wire value.
    pub unit: &'static str,
    /// Smallest value the controller accepts.
    pub min: i32,
    /// Largest value the controller accepts.
    pub max: i32,
    /// It can change only while the controller is disarmed.
    pub disarmed_only: bool,
    /// What it is, and any bound that depends on another parameter.
    pub meaning: &'static str,
}

/// Every parameter, by id.
pub const PARAMS: &[ParamInfo] = &[
    ParamInfo {
        id: 1,
        name: "dead_band_px",
        unit: "px",
        min: 1,
        max: 500,
        disarmed_only: false,
        meaning: "control dead band in x and y",
    },
    ParamInfo {
        id: 2,
        name: "dead_band_disp",
        unit: "1/16 px",
        min: 8,
        max: 1600,
        disarmed_only: false,
        meaning: "control dead band in disparity",
    },
    ParamInfo {
        id: 3,
        name: "min_speed",
        unit: "per mille",
        min: 1,
        max: 1000,
        disarmed_only: false,
        meaning: "speed at the start threshold (at most max_speed)",
    },
    ParamInfo {
        id: 4,
        name: "max_speed",
        unit: "per mille",
        min: 1,
        max: 1000,
        disarmed_only: true,
        meaning: "the supervisor's speed cap (at least min_speed)",
    },
    ParamInfo {
        id: 5,
        name: "mode",
        unit: "0 attractor, 1 fixed target, 2 teach by showing",
        min: 0,
        max: 2,
        disarmed_only: true,
        meaning: "how the desired view is chosen",
    },
    ParamInfo {
        id: 6,
        name: "resume_frames",
        unit: "frames",
        min: 1,
        max: 60,
        disarmed_only: true,
        meaning: "consecutive consistent frames to resume tracking",
    },
    ParamInfo {
        id: 7,
        name: "max_move_ms",
        unit: "ms",
        min: 100,
        max: 30_000,
        disarmed_only: true,
        meaning: "longest continuous move",
    },
];

/// The parameter with this id.
pub fn by_id(id: u16) -> Option<&'static ParamInfo> {
    PARAMS.iter().find(|p| p.id == id)
}

/// The parameter with this name (or this id written as a number).
pub fn by_name(name: &str) -> Option<&'static ParamInfo> {
    let name = name.trim();
    PARAMS
        .iter()
        .find(|p| p.name == name)
        .or_else(|| name.parse::<u16>().ok().and_then(by_id))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_describes_exactly_the_ids_the_controller_knows() {
        assert_eq!(PARAMS.len(), Param::ALL.len());
        for (info, param) in PARAMS.iter().zip(Param::ALL) {
            assert_eq!(info.id, param.code(), "{}", info.name);
        }
        assert_eq!(Param::from_code(0), None);
        assert_eq!(Param::from_code(8), None);
    }
}
