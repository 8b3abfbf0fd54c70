//! A perspective camera that frames the avatar's head (millimetres, right-handed, +y up, looking down -z).

use super::avatar::{Avatar, Material};
use glam::camera::rh::{proj::directx::perspective, view::look_at_mat4};
use glam::{Mat4, Vec3};

/// Where the camera looks from and how wide it sees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub eye: Vec3,
    pub target: Vec3,
    /// Vertical field of view, radians.
    pub fov_y: f32,
    pub near: f32,
    pub far: f32,
}

impl Camera {
    /// Frames the skin's neutral bounds from the front so that the head fills most of a square image; for
    /// other aspect ratios the narrower side still fits the head.
    pub fn framing(avatar: &Avatar) -> Camera {
        let (lo, hi) = avatar
            .bounds(Material::Skin)
            .unwrap_or((Vec3::splat(-120.0), Vec3::splat(120.0)));
        let size = hi - lo;
        // Frame from just above the crown down to the neck.
        let bottom = lo.y + 0.06 * size.y;
        let top = hi.y + 0.04 * size.y;
        let target = Vec3::new(
            0.5 * (lo.x + hi.x),
            0.5 * (bottom + top),
            0.5 * (lo.z + hi.z),
        );
        let fov_y = 22f32.to_radians();
        let half = 0.5 * (top - bottom).max(size.x * 1.15);
        let dist = half / (0.5 * fov_y).tan() + 0.5 * size.z;
        Camera {
            eye: target + Vec3::new(0.0, 0.03 * size.y, dist),
            target,
            fov_y,
            near: dist * 0.2,
            far: dist * 4.0,
        }
    }

    pub fn view(&self) -> Mat4 {
        look_at_mat4(self.eye, self.target, Vec3::Y)
    }

    /// Projection for a `width` x `height` target. In portrait targets the horizontal field keeps the
    /// framing's vertical angle, so the head is not cut at the sides.
    pub fn projection(&self, width: u32, height: u32) -> Mat4 {
        let aspect = width.max(1) as f32 / height.max(1) as f32;
        let fov = if aspect < 1.0 {
            2.0 * ((0.5 * self.fov_y).tan() / aspect).atan()
        } else {
            self.fov_y
        };
        perspective(fov, aspect, self.near, self.far)
    }

    pub fn view_proj(&self, width: u32, height: u32) -> Mat4 {
        self.projection(width, height) * self.view()
    }
}
