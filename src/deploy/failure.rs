//! Why a rollout failed, as a type: the REPORT counts failures by kind, never by searching
//! their text.

/// Why a rollout failed (its first reason).
#[derive(Debug, Clone, PartialEq, thiserror::Error, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum RolloutFailure {
    /// The pelvis went below the upright height or tilted past the upright angle.
    #[error("fell at {time_s:.2} s (pelvis {pelvis_m:.2} m, tilt {tilt_deg:.0} deg)")]
    Fell {
        /// When (s).
        time_s: f64,
        /// Pelvis height then (m).
        pelvis_m: f64,
        /// Pelvis tilt then (deg).
        tilt_deg: f64,
    },
    /// The physics blew up.
    #[error("{message}")]
    Diverged {
        /// The simulator's error.
        message: String,
    },
    /// The reference's source failed: a generator error, a non-finite reference, the
    /// direct-EE IK.
    #[error("{message}")]
    Generator {
        /// What failed, and when.
        message: String,
    },
    /// The rollout could not be set up (model frames, scenario, tracker, physics step).
    #[error("{message}")]
    Setup {
        /// What is wrong.
        message: String,
    },
    /// The metrics could not be computed.
    #[error("metrics: {message}")]
    Metrics {
        /// The metric crate's error.
        message: String,
    },
    /// The rollout ran to its end, and a success criterion of the scenario was not met.
    #[error("{0}")]
    Criterion(CriterionFailure),
    /// A panic inside the rollout, caught by the suite.
    #[error("panic: {message}")]
    Panic {
        /// The panic's message.
        message: String,
    },
}

/// Which success criterion failed, and by how much.
#[derive(Debug, Clone, PartialEq, thiserror::Error, serde::Serialize, serde::Deserialize)]
#[serde(tag = "criterion", rename_all = "snake_case")]
pub enum CriterionFailure {
    /// A drawer left open.
    #[error("{object} still {:.1} cm open (> {:.1} cm)", .open_m * 100.0, .tolerance_m * 100.0)]
    DrawerOpen {
        /// The drawer.
        object: String,
        /// Its opening (m).
        open_m: f64,
        /// The criterion's tolerance (m).
        tolerance_m: f64,
    },
    /// An object still in a hand at the end.
    #[error("{object} is still held")]
    StillHeld {
        /// The object.
        object: String,
    },
    /// An object outside its target region.
    #[error("{object} at ({:.2}, {:.2}, {:.2}) m, outside its target region", .position[0], .position[1], .position[2])]
    OutsideRegion {
        /// The object.
        object: String,
        /// Where it is (m).
        position: [f64; 3],
    },
    /// An object in its region but tilted past the criterion's angle.
    #[error("{object} tilted {tilt_deg:.0} deg")]
    Tilted {
        /// The object.
        object: String,
        /// Its tilt (deg).
        tilt_deg: f64,
    },
}

impl RolloutFailure {
    /// The short class the REPORT counts failures by.
    pub fn class(&self) -> &'static str {
        match self {
            Self::Fell { .. } => "fell",
            Self::Diverged { .. } => "physics diverged",
            Self::Generator { .. } => "generator error",
            Self::Setup { .. } => "setup error",
            Self::Metrics { .. } => "metrics error",
            Self::Panic { .. } => "panic",
            Self::Criterion(c) => match c {
                CriterionFailure::DrawerOpen { .. } => "drawer not closed",
                CriterionFailure::StillHeld { .. } => "object still held",
                CriterionFailure::OutsideRegion { .. } => "object outside target",
                CriterionFailure::Tilted { .. } => "object tilted",
            },
        }
    }

    /// Whether the rollout errored (the harness, not the robot, failed): a physics blow-up,
    /// a generator, setup or metrics error, or a panic. Such a rollout has no metrics.
    pub fn is_error(&self) -> bool {
        matches!(
            self,
            Self::Diverged { .. }
                | Self::Generator { .. }
                | Self::Setup { .. }
                | Self::Metrics { .. }
                | Self::Panic { .. }
        )
    }

    /// A setup failure with this message.
    pub fn setup(message: impl std::fmt::Display) -> Self {
        Self::Setup {
            message: message.to_string(),
        }
    }

    /// A generator failure with this message.
    pub fn generator(message: impl std::fmt::Display) -> Self {
        Self::Generator {
            message: message.to_string(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_read_as_they_did_and_classes_follow_the_kind() {
        let fell = RolloutFailure::Fell {
            time_s: 17.256,
            pelvis_m: 0.583,
            tilt_deg: 46.4,
        };
        assert_eq!(
            fell.to_string(),
            "fell at 17.26 s (pelvis 0.58 m, tilt 46 deg)"
        );
        assert_eq!(fell.class(), "fell");
        let open = RolloutFailure::Criterion(CriterionFailure::DrawerOpen {
            object: "drawer".into(),
            open_m: 0.0234,
            tolerance_m: 0.01,
        });
        assert_eq!(open.to_string(), "drawer still 2.3 cm open (> 1.0 cm)");
        assert_eq!(open.class(), "drawer not closed");
        let out = RolloutFailure::Criterion(CriterionFailure::OutsideRegion {
            object: "bottle".into(),
            position: [2.361, -0.16, 0.78],
        });
        assert_eq!(
            out.to_string(),
            "bottle at (2.36, -0.16, 0.78) m, outside its target region"
        );
        // a message that happens to contain another class's words is still its own kind
        let g = RolloutFailure::generator("tilted reference: the drawer is open (");
        assert_eq!(g.class(), "generator error");
        // serialized with its kind, and read back
        let json = serde_json::to_string(&out).unwrap();
        assert!(json.contains("\"kind\":\"criterion\""), "{json}");
        assert_eq!(serde_json::from_str::<RolloutFailure>(&json).unwrap(), out);
    }
}
