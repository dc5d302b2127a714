//! Cameras map a pixel to a ray origin and a spatial coordinate direction.
//!
//! Conventions are Blender's, so a Blender camera maps one to one: the camera
//! looks along its local −Z with local +Y up; `rotation` is camera-to-world.
//! Lens shift is in units of the larger image dimension. Pixel (col, row)
//! has row 0 at the top. A moving camera's directions are aberrated by its
//! [`Observer`] (see [`crate::observer`]).

use glam::{DMat3, DVec3};

use crate::observer::{Motion, Observer};
use crate::sky::equirect_to_direction;

#[derive(Clone, Debug)]
pub enum Projection {
    /// Pinhole with the half-extent of the image plane at unit distance.
    Pinhole { half_width: f64, half_height: f64, shift_x: f64, shift_y: f64 },
    /// Full-sphere equirectangular panorama (the sky's mapping, in camera axes).
    Equirectangular,
}

#[derive(Clone, Debug)]
pub struct Camera {
    pub position: DVec3,
    pub rotation: DMat3,
    pub width: usize,
    pub height: usize,
    pub projection: Projection,
    /// How the camera moves, and whether its light is Doppler-shifted.
    pub motion: Motion,
    pub shift_light: bool,
    /// `motion` resolved at the camera's event (`Scene::check_camera` sets
    /// it; None at rest, or before the camera was checked against a scene).
    pub observer: Option<Observer>,
}

impl Camera {
    /// Pinhole camera from a vertical field of view (pixels square).
    pub fn pinhole_vfov(position: DVec3, rotation: DMat3, vfov_rad: f64, width: usize, height: usize, shift: (f64, f64)) -> Camera {
        let half_height = (0.5 * vfov_rad).tan();
        let half_width = half_height * width as f64 / height as f64;
        Camera {
            position,
            rotation,
            width,
            height,
            projection: Projection::Pinhole { half_width, half_height, shift_x: shift.0, shift_y: shift.1 },
            motion: Motion::AtRest,
            shift_light: true,
            observer: None,
        }
    }

    /// Camera-to-world rotation looking from `position` at `target`, `up` roughly up.
    pub fn look_at_rotation(position: DVec3, target: DVec3, up: DVec3) -> Option<DMat3> {
        let back = (position - target).try_normalize()?;
        let right = up.cross(back).try_normalize()?;
        let true_up = back.cross(right);
        Some(DMat3::from_cols(right, true_up, back))
    }

    /// World coordinate direction of the ray through the image point (fx,
    /// fy), fractions of the image width and height from the top-left corner
    /// (pixel centres at +0.5), aberrated when the camera moves.
    pub fn direction(&self, fx: f64, fy: f64) -> DVec3 {
        let pixel = self.frame_direction(fx, fy);
        match &self.observer {
            Some(o) => o.ray_direction(pixel),
            None => pixel,
        }
    }

    /// The direction the image point (fx, fy) looks along in the camera's
    /// own frame, world axes (`direction` before aberration).
    pub fn frame_direction(&self, fx: f64, fy: f64) -> DVec3 {
        // The rotation is orthonormal: one normalisation, after it, suffices.
        let local = match self.projection {
            Projection::Pinhole { .. } => {
                let (x, y) = self.image_plane(fx, fy);
                DVec3::new(x, y, -1.0)
            }
            Projection::Equirectangular => equirect_to_direction(fx, fy),
        };
        (self.rotation * local).normalize()
    }

    /// A pinhole's image-plane point (at unit distance, camera axes) of the
    /// image point (fx, fy); (0, 0) for a panorama.
    fn image_plane(&self, fx: f64, fy: f64) -> (f64, f64) {
        match self.projection {
            Projection::Pinhole { half_width, half_height, shift_x, shift_y } => {
                let span = 2.0 * half_width.max(half_height);
                ((2.0 * fx - 1.0) * half_width + shift_x * span, (1.0 - 2.0 * fy) * half_height + shift_y * span)
            }
            Projection::Equirectangular => (0.0, 0.0),
        }
    }

    /// The solid angle per pixel² of the camera's own frame at the image
    /// point (fx, fy): dX dY/|p|³ for a pinhole's image-plane point p at unit
    /// distance, sin θ dθ dφ for a panorama.
    pub fn pixel_solid_angle(&self, fx: f64, fy: f64) -> f64 {
        let (w, h) = (self.width as f64, self.height as f64);
        match self.projection {
            Projection::Pinhole { half_width, half_height, .. } => {
                let (x, y) = self.image_plane(fx, fy);
                (2.0 * half_width / w) * (2.0 * half_height / h) / (x * x + y * y + 1.0).powf(1.5)
            }
            Projection::Equirectangular => (std::f64::consts::TAU / w) * (std::f64::consts::PI / h) * (std::f64::consts::PI * fy).sin(),
        }
    }

    /// The direction through the centre of pixel (col, row).
    pub fn pixel_direction(&self, col: usize, row: usize) -> DVec3 {
        self.direction((col as f64 + 0.5) / self.width as f64, (row as f64 + 0.5) / self.height as f64)
    }
}
