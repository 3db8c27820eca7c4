//! From the neural field to pixels (paper sec. 3.3): camera rays ([`rays`]), where to
//! sample them and which samples to skip ([`sampling`]), the integration along each ray
//! ([`volume`]), and the renderer that runs them for a batch ([`renderer`]).

pub mod rays;
pub mod renderer;
pub mod sampling;
pub mod volume;

pub use renderer::{render, RenderOptions, RenderSwitches, Rendered, SampleCounts, SampleData};
