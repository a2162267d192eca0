//! The software cameras: a pinhole model ([`camera`]), a z-buffered rasteriser ([`raster`]) and
//! the scene drawn with it ([`scene`]).

pub mod camera;
pub mod raster;
pub mod scene;

pub use camera::{external_pose, eye_in_hand_pose, CameraConfig};
pub use scene::{render, Overlay, Scratch};

use crate::sim::World;

/// Renders the eye-in-hand view (fingers at the image edges) into `rgb` (`n x n x 3`).
pub fn render_in_hand(world: &World, config: &CameraConfig, rgb: &mut [u8], scratch: &mut Scratch) {
    render(world, &eye_in_hand_pose(world), config, Overlay::Fingers, rgb, scratch);
}

/// Renders the fixed external view (gripper drawn as boxes) into `rgb` (`n x n x 3`).
pub fn render_external(
    world: &World,
    config: &CameraConfig,
    rgb: &mut [u8],
    scratch: &mut Scratch,
) {
    render(world, &external_pose(), config, Overlay::Gripper, rgb, scratch);
}
