//! One module per command group of the `wbumi` binary: each parses its arguments, calls the
//! library and prints.

pub mod bench;
pub mod policy;

use std::path::Path;

use anyhow::{anyhow, Context, Result};

use wbumi::control::BalanceGains;
use wbumi::robot::{self, ActuatorTable, RobotModel};

/// Reads a TOML file of balance gains (the fields it leaves out keep their defaults) and
/// checks them.
pub fn read_balance_gains(path: &Path) -> Result<BalanceGains> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let gains = toml::from_str::<BalanceGains>(&text)
        .with_context(|| format!("{}: not balance gains", path.display()))?;
    gains
        .check()
        .map_err(|(field, message)| anyhow!("{}: {field}: {message}", path.display()))?;
    Ok(gains)
}

pub fn load_default() -> Result<(RobotModel, ActuatorTable)> {
    robot::load_g1().context("loading wbumi's G1 model")
}
