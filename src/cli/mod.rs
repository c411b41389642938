//! One module per command group of the `wbumi` binary: each parses its arguments, calls the
//! library and prints.

pub mod policy;
