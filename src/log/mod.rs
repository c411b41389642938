//! The log stage: recordings of rollouts for people to look at. [`mcap`] writes MCAP files
//! (Foxglove frame transforms in protobuf plus JSON channels) that Foxglove and Rerun open;
//! with the `rerun` feature, `rerun_rrd` writes native Rerun recordings.

pub mod mcap;
/// Rerun `.rrd` recordings (cargo feature `rerun`).
#[cfg(feature = "rerun")]
pub mod rerun_rrd;

pub use self::mcap::{LogError, McapRecorder};

use std::path::{Path, PathBuf};

use crate::deploy::RolloutTick;
use crate::robot::RobotModel;

/// The recorders a rollout writes to (any of MCAP and Rerun), behind one call per tick.
pub struct RolloutRecorders {
    mcap: Option<(McapRecorder<std::io::BufWriter<std::fs::File>>, PathBuf)>,
    #[cfg(feature = "rerun")]
    rerun: Option<(rerun_rrd::RerunRecorder, PathBuf)>,
    error: Option<LogError>,
}

impl RolloutRecorders {
    /// Opens the recorders asked for. Asking for Rerun in a build without the `rerun`
    /// feature is an error that says how to get it.
    pub fn create(
        model: &RobotModel,
        scenario: &crate::scenario::Scenario,
        mcap: Option<&Path>,
        rerun: Option<&Path>,
        rerun_spawn: bool,
    ) -> Result<Self, LogError> {
        let _ = scenario;
        let mcap = match mcap {
            Some(p) => Some((McapRecorder::create(p, model)?, p.to_path_buf())),
            None => None,
        };
        #[cfg(feature = "rerun")]
        let rerun = match (rerun, rerun_spawn) {
            (Some(p), _) => {
                let mut r = rerun_rrd::RerunRecorder::create(p, model)?;
                r.log_scene(scenario)?;
                Some((r, p.to_path_buf()))
            }
            (None, true) => {
                let mut r = rerun_rrd::RerunRecorder::spawn(model)?;
                r.log_scene(scenario)?;
                Some((r, PathBuf::from("<rerun viewer>")))
            }
            (None, false) => None,
        };
        #[cfg(not(feature = "rerun"))]
        if rerun.is_some() || rerun_spawn {
            return Err(LogError::Feature {
                file: rerun.map_or("<rerun viewer>".into(), |p| p.display().to_string()),
                message: "this wbumi was built without the `rerun` feature (cargo build --release --features rerun); MCAP recordings open in Rerun too".into(),
            });
        }
        Ok(Self {
            mcap,
            #[cfg(feature = "rerun")]
            rerun,
            error: None,
        })
    }

    /// Records one tick (errors are kept and returned by [`Self::finish`]).
    pub fn record(&mut self, tick: &RolloutTick<'_>) {
        if let Some((r, _)) = self.mcap.as_mut() {
            r.record(&tick.tick);
            r.record_rollout(tick);
        }
        #[cfg(feature = "rerun")]
        if let Some((r, _)) = self.rerun.as_mut() {
            if let Err(e) = r.record(&tick.tick).and_then(|_| r.record_rollout(tick)) {
                self.error.get_or_insert(e);
            }
        }
    }

    /// Finishes every file; returns the paths written.
    pub fn finish(self) -> Result<Vec<PathBuf>, LogError> {
        if let Some(e) = self.error {
            return Err(e);
        }
        let mut out = Vec::new();
        if let Some((r, p)) = self.mcap {
            r.finish()?;
            out.push(p);
        }
        #[cfg(feature = "rerun")]
        if let Some((r, p)) = self.rerun {
            r.finish()?;
            out.push(p);
        }
        Ok(out)
    }
}
