//! placeholder until the env lands
