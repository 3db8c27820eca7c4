//! Helpers shared by more than one test binary.

use tch::nn::VarStore;

/// Sets every noise strength of a model (the synthesis' and the super-resolution's) to
/// `value`. Untrained strengths are zero, which makes every noise mode render the same
/// picture, so a test that tells the modes apart needs them set first.
pub fn set_noise_strengths(vs: &VarStore, value: f64) {
    tch::no_grad(|| {
        for (name, mut v) in vs.variables() {
            if name.ends_with("noise_strength") {
                let _ = v.fill_(value);
            }
        }
    });
}
