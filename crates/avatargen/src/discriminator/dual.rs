//! EG3D's dual discrimination: the discriminator sees the final image and the raw
//! neural render together, so the super-resolution stays consistent with the render.

use crate::stylegan::upfirdn::resize_bilinear_aa;
use tch::Tensor;

/// The dual discriminator's input: `image` (B, 3, R, R) ⊕ `raw` (B, 3, r, r) resized
/// bilinearly (antialiased) to R.
pub fn dual_input(image: &Tensor, raw: &Tensor) -> Tensor {
    let r = image.size()[3];
    Tensor::cat(&[image.shallow_clone(), resize_bilinear_aa(raw, r)], 1)
}
