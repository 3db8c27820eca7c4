//! Text for text-guided editing: CLIP's tokenizer ([`tokenizer`]) and the user's
//! TorchScript CLIP ([`clip`]).

pub mod clip;
pub mod tokenizer;

pub use clip::Clip;
pub use tokenizer::ClipTokenizer;
