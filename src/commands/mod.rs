pub mod eval;
pub mod filter;
pub mod noise;
pub mod sample;
