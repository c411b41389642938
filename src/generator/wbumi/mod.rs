//! The WB-UMI generator (paper section "WB-UMI: Real-Time EE-Conditioned Generation"). This
//! stage so far holds the representations ([`repr`]); the masked flow-matching DiT, its
//! training and streaming inference build on them.

pub mod repr;
