//! Cameras around the head: named views, turntables, and fitting the view to what is drawn.

use anyhow::{Result, bail};
use hairbrush_core::glam::{Mat4, Vec3};
use hairbrush_core::head::HeadFrame;

/// A named view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// From the face side (+z).
    Front,
    /// From behind.
    Back,
    /// From the character's left (+x).
    Left,
    /// From the character's right (−x).
    Right,
    /// From above.
    Top,
    /// Front-left, a little above: the usual portrait view.
    ThreeQuarter,
}

impl View {
    /// Parses a view name.
    pub fn parse(name: &str) -> Result<Self> {
        Ok(match name {
            "front" => View::Front,
            "back" => View::Back,
            "left" => View::Left,
            "right" => View::Right,
            "top" => View::Top,
            "three-quarter" => View::ThreeQuarter,
            other => {
                bail!("unknown view {other:?}: use front, back, left, right, top or three-quarter")
            }
        })
    }

    /// Direction from the target to the eye.
    pub fn direction(self) -> Vec3 {
        match self {
            View::Front => Vec3::new(0.0, 0.05, 1.0),
            View::Back => Vec3::new(0.0, 0.05, -1.0),
            View::Left => Vec3::new(1.0, 0.05, 0.0),
            View::Right => Vec3::new(-1.0, 0.05, 0.0),
            View::Top => Vec3::new(0.0, 1.0, 0.35),
            View::ThreeQuarter => Vec3::new(0.75, 0.25, 0.8),
        }
        .normalize()
    }
}

/// A perspective camera looking at a target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Point looked at.
    pub target: Vec3,
    /// Direction from the target to the eye (unit).
    pub direction: Vec3,
    /// Distance from the target.
    pub distance: f32,
    /// Vertical field of view, radians.
    pub fov_y: f32,
    /// Head radius, for sizing guide tubes.
    pub head_radius: f32,
}

impl Camera {
    /// A camera that frames the box `(lo, hi)` from `direction`.
    pub fn framing(lo: Vec3, hi: Vec3, direction: Vec3, frame: &HeadFrame) -> Self {
        let fov_y = 28f32.to_radians();
        let target = (lo + hi) * 0.5;
        let radius = ((hi - lo) * 0.5).length().max(frame.radius);
        Self {
            target,
            direction: direction.normalize(),
            distance: radius / (fov_y * 0.5).sin() * 0.92,
            fov_y,
            head_radius: frame.radius,
        }
    }

    /// The camera turned about the vertical axis by `angle` radians.
    pub fn orbit(&self, angle: f32) -> Self {
        let (s, c) = angle.sin_cos();
        let d = self.direction;
        Self {
            direction: Vec3::new(c * d.x + s * d.z, d.y, -s * d.x + c * d.z).normalize(),
            ..*self
        }
    }

    /// View-projection matrix and eye position.
    pub fn matrices(&self, aspect: f32) -> (Mat4, Vec3) {
        let eye = self.target + self.direction * self.distance;
        let up = if self.direction.y.abs() > 0.95 {
            Vec3::Z
        } else {
            Vec3::Y
        };
        let view = hairbrush_core::glam::camera::rh::view::look_at_mat4(eye, self.target, up);
        let near = (self.distance * 0.05).max(1e-3);
        // WebGPU clip space: depth in [0, 1], y up.
        let proj = hairbrush_core::glam::camera::rh::proj::directx::perspective(
            self.fov_y,
            aspect,
            near,
            self.distance * 4.0,
        );
        (proj * view, eye)
    }

    /// The key light: from above, in front and to the camera's left.
    pub fn light_direction(&self) -> Vec3 {
        let side = Vec3::Y.cross(self.direction).normalize_or_zero();
        (self.direction * 0.8 + Vec3::Y * 0.9 - side * 0.5).normalize()
    }

    /// Radius of guide tubes.
    pub fn guide_radius(&self) -> f32 {
        0.03 * self.head_radius
    }
}
