//! Report artefacts: images and animations of rollouts.

pub mod image;

pub use image::Rgb;
