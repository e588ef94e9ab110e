pub mod eval;
pub mod filter;
pub mod health;
pub mod info;
pub mod noise;
pub mod render;
pub mod sample;
pub mod scene;
