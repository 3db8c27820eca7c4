//! `avatargen bench`: where the time goes, measured on this machine: the generator by
//! stage ([`generator`]), training throughput ([`training`]), the geometry engine's
//! queries ([`geometry`]) and the dataset loader ([`data`]).

pub mod data;
pub mod generator;
pub mod geometry;
pub mod training;

use std::time::Duration;

/// The median of timings (the upper one of an even count).
fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}
