//! The camera controller: orbit about a target, pan, zoom, fly, framing and reset. Pure math on
//! [`velvet_scene::Camera`], tested without a window.
//!
//! The camera sits on a sphere about `target` with an azimuth and an elevation measured against
//! the scene's up axis ([`world_up`]); with +y up this is exactly [`velvet_scene::Orbit`]
//! (azimuth from +z towards +x). Pointer movements are in pixels, image y downwards. Until the
//! first change the controller returns the scene's camera bit for bit, so an untouched view
//! renders exactly like `velvet render`.

use glam::{Vec2, Vec3};
use velvet_scene::Camera;

/// Degrees of orbit (or of looking around in fly mode) per pixel of pointer movement.
pub const DEG_PER_PIXEL: f32 = 0.3;
/// Largest elevation above or below the horizon, degrees (keeps the view off the up axis).
pub const MAX_ELEVATION_DEG: f32 = 89.0;
/// Allowed vertical field of view, degrees.
pub const FOV_RANGE_DEG: (f32, f32) = (5.0, 120.0);
/// Closest and farthest orbit distance, in scene radii.
pub const ZOOM_RANGE: (f32, f32) = (1e-3, 50.0);
/// Fly speed, scene radii per second.
pub const FLY_SPEED: f32 = 0.5;
/// Fly speed factor while shift is held.
pub const FAST_FACTOR: f32 = 4.0;

/// How a left drag moves the camera.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CameraMode {
    /// Orbit about the target.
    #[default]
    Orbit,
    /// Turn the view about the eye (first-person); WASD moves in both modes.
    Fly,
}

/// The scene's up axis for `camera`: ±y when its up vector is closest to the y axis, +z when
/// closest to +z (z-up scenes), else +y (the project's convention; a camera looking straight
/// down names some horizontal axis, such as -z, as its image up).
pub fn world_up(camera: &Camera) -> Vec3 {
    let u = camera.up.normalize_or(Vec3::Y);
    let a = u.abs();
    if a.y >= a.x && a.y >= a.z {
        Vec3::Y * u.y.signum()
    } else if a.z >= a.x && u.z > 0.0 {
        Vec3::Z
    } else {
        Vec3::Y
    }
}

/// Radius of the sphere around `bounds` (half its diagonal), metres; `None` for empty or
/// non-finite bounds.
pub fn bounds_radius(bounds: (Vec3, Vec3)) -> Option<f32> {
    let (lo, hi) = bounds;
    (lo.is_finite() && hi.is_finite() && hi.cmpge(lo).all()).then(|| 0.5 * (hi - lo).length())
}

/// Where `point` goes when dragged by `delta_px` in a view of `camera` that is `viewport_px`
/// pixels large: it stays at its depth along the view direction and follows the pointer exactly.
pub fn move_in_view_plane(camera: &Camera, viewport_px: Vec2, point: Vec3, delta_px: Vec2) -> Vec3 {
    let f = camera.frame(viewport_px.x / viewport_px.y);
    let depth = (point - f.origin).dot(f.forward).max(1e-6);
    let metres_per_pixel = 2.0 * depth * f.tan_half_fov_y / viewport_px.y;
    point + (f.right * delta_px.x - f.up * delta_px.y) * metres_per_pixel
}

/// Orbit / pan / zoom / fly camera state.
#[derive(Clone, Debug)]
pub struct CameraController {
    /// What a left drag does.
    pub mode: CameraMode,
    target: Vec3,
    distance: f32,
    azimuth_deg: f32,
    elevation_deg: f32,
    fov_y_deg: f32,
    up: Vec3,
    front: Vec3,
    side: Vec3,
    scene_radius: f32,
    home: Camera,
    /// The camera returned while nothing has changed it (the scene's, bit for bit).
    exact: Option<Camera>,
}

impl CameraController {
    /// A controller starting at (and resetting to) `home`, for a scene of `bounds` (metres).
    pub fn new(home: Camera, bounds: (Vec3, Vec3)) -> CameraController {
        let up = world_up(&home);
        let reference = if up.z.abs() < 0.9 { Vec3::Z } else { Vec3::X };
        let front = (reference - up * up.dot(reference)).normalize();
        let side = up.cross(front);
        let d = home.position - home.target;
        let distance = d.length().max(1e-6);
        let scene_radius = bounds_radius(bounds).filter(|r| *r > 0.0).unwrap_or(distance);
        CameraController {
            mode: CameraMode::Orbit,
            target: home.target,
            distance,
            azimuth_deg: d.dot(side).atan2(d.dot(front)).to_degrees(),
            elevation_deg: (d.dot(up) / distance).clamp(-1.0, 1.0).asin().to_degrees(),
            fov_y_deg: home.fov_y_deg,
            up,
            front,
            side,
            scene_radius,
            home,
            exact: Some(home),
        }
    }

    /// The camera to render with.
    pub fn camera(&self) -> Camera {
        self.exact.unwrap_or(Camera {
            position: self.eye(),
            target: self.target,
            up: self.up,
            fov_y_deg: self.fov_y_deg,
        })
    }

    /// Whether the camera is still the home camera.
    pub fn is_home(&self) -> bool {
        self.exact == Some(self.home)
    }

    /// The point orbited about, metres.
    pub fn target(&self) -> Vec3 {
        self.target
    }

    /// Distance from the eye to the target, metres.
    pub fn distance(&self) -> f32 {
        self.distance
    }

    /// Azimuth about the up axis, degrees.
    pub fn azimuth_deg(&self) -> f32 {
        self.azimuth_deg
    }

    /// Elevation above the plane normal to the up axis, degrees.
    pub fn elevation_deg(&self) -> f32 {
        self.elevation_deg
    }

    /// Vertical field of view, degrees.
    pub fn fov_y_deg(&self) -> f32 {
        self.fov_y_deg
    }

    /// The scene's up axis.
    pub fn up(&self) -> Vec3 {
        self.up
    }

    /// Radius of the scene's bounding sphere, metres (scales zoom limits and fly speed).
    pub fn scene_radius(&self) -> f32 {
        self.scene_radius
    }

    /// Unit vector from the target to the eye.
    fn direction(&self) -> Vec3 {
        let (sa, ca) = self.azimuth_deg.to_radians().sin_cos();
        let (se, ce) = self.elevation_deg.to_radians().sin_cos();
        ce * (sa * self.side + ca * self.front) + se * self.up
    }

    /// The eye position, metres.
    pub fn eye(&self) -> Vec3 {
        match self.exact {
            Some(c) => c.position,
            None => self.target + self.distance * self.direction(),
        }
    }

    fn touch(&mut self) {
        if self.exact.take().is_some() {
            // Leaving the exact camera: clamp the pose into the controller's range.
            self.elevation_deg = self.elevation_deg.clamp(-MAX_ELEVATION_DEG, MAX_ELEVATION_DEG);
        }
    }

    /// Orbits about the target for a pointer movement of `delta_px`: dragging right turns the
    /// scene to the right, dragging down shows it from higher up.
    pub fn orbit(&mut self, delta_px: Vec2) {
        self.touch();
        self.azimuth_deg = wrap_degrees(self.azimuth_deg - delta_px.x * DEG_PER_PIXEL);
        self.elevation_deg = (self.elevation_deg + delta_px.y * DEG_PER_PIXEL)
            .clamp(-MAX_ELEVATION_DEG, MAX_ELEVATION_DEG);
    }

    /// Turns the view about the eye (fly mode): dragging right looks right, down looks down.
    pub fn look(&mut self, delta_px: Vec2) {
        let eye = self.eye();
        self.orbit(delta_px);
        self.target = eye - self.distance * self.direction();
    }

    /// Pans so that the point at the target's depth follows the pointer, in a view
    /// `viewport_height_px` pixels high.
    pub fn pan(&mut self, delta_px: Vec2, viewport_height_px: f32) {
        let f = self.camera().frame(1.0);
        let metres_per_pixel = 2.0 * self.distance * f.tan_half_fov_y / viewport_height_px.max(1.0);
        self.touch();
        self.target += (f.up * delta_px.y - f.right * delta_px.x) * metres_per_pixel;
    }

    /// Multiplies the distance to the target by `factor` (< 1 moves closer), within
    /// [`ZOOM_RANGE`] scene radii.
    pub fn zoom(&mut self, factor: f32) {
        if !(factor.is_finite() && factor > 0.0) {
            return;
        }
        self.touch();
        let (lo, hi) = (ZOOM_RANGE.0 * self.scene_radius, ZOOM_RANGE.1 * self.scene_radius);
        self.distance = (self.distance * factor).clamp(lo, hi);
    }

    /// Moves eye and target together by `local` (x = image right, y = scene up, z = forward)
    /// times the fly speed over `seconds`.
    pub fn fly(&mut self, local: Vec3, seconds: f32, fast: bool) {
        if local == Vec3::ZERO || seconds.is_nan() || seconds <= 0.0 {
            return;
        }
        let f = self.camera().frame(1.0);
        let speed = FLY_SPEED * self.scene_radius * if fast { FAST_FACTOR } else { 1.0 };
        self.touch();
        self.target +=
            (f.right * local.x + self.up * local.y + f.forward * local.z) * speed * seconds;
    }

    /// Sets the vertical field of view (clamped to [`FOV_RANGE_DEG`]); keeps the pose.
    pub fn set_fov_y_deg(&mut self, fov: f32) {
        let fov = fov.clamp(FOV_RANGE_DEG.0, FOV_RANGE_DEG.1);
        self.fov_y_deg = fov;
        if let Some(c) = &mut self.exact {
            c.fov_y_deg = fov;
        }
    }

    /// Targets the centre of `bounds` from a distance at which their bounding sphere fits the
    /// view of `aspect` (width / height), keeping the view direction. Ignores empty bounds.
    pub fn frame_bounds(&mut self, bounds: (Vec3, Vec3), aspect: f32) {
        let Some(r) = bounds_radius(bounds) else { return };
        let r = r.max(self.scene_radius * ZOOM_RANGE.0);
        let t = (0.5 * self.fov_y_deg.to_radians()).tan();
        let half = t.atan().min((aspect * t).atan());
        self.touch();
        self.target = 0.5 * (bounds.0 + bounds.1);
        let (lo, hi) = (ZOOM_RANGE.0 * self.scene_radius, ZOOM_RANGE.1 * self.scene_radius);
        self.distance = (1.05 * r / half.sin()).clamp(lo, hi);
    }

    /// Returns to the home camera.
    pub fn reset(&mut self) {
        let mode = self.mode;
        let radius = self.scene_radius;
        *self = CameraController::new(self.home, (Vec3::ZERO, Vec3::ZERO));
        self.scene_radius = radius;
        self.mode = mode;
    }
}

fn wrap_degrees(a: f32) -> f32 {
    (a + 180.0).rem_euclid(360.0) - 180.0
}

#[cfg(test)]
mod tests {
    use super::*;

    const BOUNDS: (Vec3, Vec3) = (Vec3::new(-1.0, -1.0, -1.0), Vec3::new(1.0, 1.0, 1.0));

    fn home() -> Camera {
        Camera::look_at(Vec3::new(0.3, 0.5, 4.0), Vec3::new(0.1, 0.2, 0.0), Vec3::Y, 40.0)
    }

    fn close(a: Vec3, b: Vec3, tol: f32) -> bool {
        (a - b).length() <= tol
    }

    /// Pixel position of `p` in a `w x h` view of `cam` (the inverse of `pixel_ray`).
    fn to_pixel(cam: &Camera, w: f32, h: f32, p: Vec3) -> Vec2 {
        let (ndc, _) = cam.frame(w / h).project(p).expect("in front of the eye");
        Vec2::new((ndc.x + 1.0) * 0.5 * w, (1.0 - ndc.y) * 0.5 * h)
    }

    #[test]
    fn untouched_controller_returns_the_scene_camera_exactly() {
        // The plane scene's camera looks straight down with -z as image up.
        for cam in
            [home(), Camera::look_at(Vec3::new(0.0, 0.15, 0.0), Vec3::ZERO, Vec3::NEG_Z, 40.0)]
        {
            let c = CameraController::new(cam, BOUNDS);
            assert_eq!(c.camera(), cam);
            assert!(c.is_home());
        }
        // The orbit parameters reproduce the position (Orbit's convention for +y up).
        let c = CameraController::new(home(), BOUNDS);
        let orbit = home().to_orbit();
        assert!((c.azimuth_deg() - orbit.azimuth_deg).abs() < 1e-3);
        assert!((c.elevation_deg() - orbit.elevation_deg).abs() < 1e-3);
        let mut moved = c.clone();
        moved.orbit(Vec2::ZERO);
        assert!(!moved.is_home());
        assert!(close(moved.camera().position, home().position, 1e-5));
    }

    #[test]
    fn world_up_is_y_unless_the_camera_is_z_up() {
        assert_eq!(world_up(&home()), Vec3::Y);
        let down = Camera::look_at(Vec3::new(0.0, 1.0, 0.0), Vec3::ZERO, Vec3::NEG_Z, 40.0);
        assert_eq!(world_up(&down), Vec3::Y);
        let z_up = Camera::look_at(Vec3::new(0.0, -3.0, 1.0), Vec3::ZERO, Vec3::Z, 40.0);
        assert_eq!(world_up(&z_up), Vec3::Z);
        let tilted =
            Camera::look_at(Vec3::new(0.0, 0.0, 3.0), Vec3::ZERO, Vec3::new(0.2, -1.0, 0.0), 40.0);
        assert_eq!(world_up(&tilted), Vec3::NEG_Y);
        let x_up = Camera::look_at(Vec3::new(0.0, 0.0, 3.0), Vec3::ZERO, Vec3::X, 40.0);
        assert_eq!(world_up(&x_up), Vec3::Y);
        // A Z-up controller orbits about z: elevation is measured from the xy-plane.
        let c = CameraController::new(z_up, BOUNDS);
        let expect = (1.0f32 / 10f32.sqrt()).asin().to_degrees();
        assert!((c.elevation_deg() - expect).abs() < 1e-3, "{}", c.elevation_deg());
    }

    #[test]
    fn orbit_keeps_target_and_distance_and_clamps_elevation() {
        let mut c = CameraController::new(home(), BOUNDS);
        let (t, d) = (c.target(), c.distance());
        c.orbit(Vec2::new(300.0, 0.0)); // 90 degrees
        let cam = c.camera();
        assert!(close(cam.target, t, 1e-6));
        assert!(((cam.position - t).length() - d).abs() < 1e-4);
        // Dragging right by 90 degrees moves the eye to the old camera's left (-x side here).
        let rel = cam.position - t;
        assert!(rel.x < -0.9 * d * c.elevation_deg().to_radians().cos(), "{rel}");
        c.orbit(Vec2::new(-300.0, 0.0));
        assert!(close(c.camera().position, home().position, 1e-4));
        // Dragging down raises the eye; elevation stops at the limit.
        let before = c.camera().position.y;
        c.orbit(Vec2::new(0.0, 10.0));
        assert!(c.camera().position.y > before);
        c.orbit(Vec2::new(0.0, 10_000.0));
        assert_eq!(c.elevation_deg(), MAX_ELEVATION_DEG);
        assert!(c.camera().validate().is_ok());
        c.orbit(Vec2::new(0.0, -20_000.0));
        assert_eq!(c.elevation_deg(), -MAX_ELEVATION_DEG);
        assert!(c.camera().validate().is_ok());
    }

    #[test]
    fn pan_makes_the_target_follow_the_pointer() {
        let (w, h) = (320.0, 200.0);
        let mut c = CameraController::new(home(), BOUNDS);
        let before = c.camera();
        let p = c.target();
        let at = to_pixel(&before, w, h, p);
        let delta = Vec2::new(37.0, -12.0);
        c.pan(delta, h);
        let after = to_pixel(&c.camera(), w, h, p);
        assert!((after - (at + delta)).length() < 1e-2, "{at} + {delta} vs {after}");
        // Panning moves eye and target together: the view direction is kept.
        let dir = |cam: Camera| (cam.target - cam.position).normalize();
        assert!(close(dir(before), dir(c.camera()), 1e-5));
    }

    #[test]
    fn zoom_scales_the_distance_within_limits() {
        let mut c = CameraController::new(home(), BOUNDS);
        let r = c.scene_radius();
        assert!((r - 3f32.sqrt()).abs() < 1e-5);
        let d = c.distance();
        c.zoom(0.5);
        assert!((c.distance() - 0.5 * d).abs() < 1e-5);
        assert!(close(c.target(), home().target, 1e-6));
        for _ in 0..100 {
            c.zoom(0.1);
        }
        assert!((c.distance() - ZOOM_RANGE.0 * r).abs() < 1e-6);
        assert!(c.camera().validate().is_ok());
        for _ in 0..100 {
            c.zoom(10.0);
        }
        assert!((c.distance() - ZOOM_RANGE.1 * r).abs() < 1e-3);
        let before = c.distance();
        for bad in [0.0, -1.0, f32::NAN, f32::INFINITY] {
            c.zoom(bad);
        }
        assert_eq!(c.distance(), before);
    }

    #[test]
    fn fly_moves_eye_and_target_together_and_look_keeps_the_eye() {
        let mut c = CameraController::new(home(), BOUNDS);
        let before = c.camera();
        let forward = (before.target - before.position).normalize();
        c.fly(Vec3::Z, 2.0, false);
        let moved = c.camera();
        let expect = forward * FLY_SPEED * c.scene_radius() * 2.0;
        assert!(close(moved.position - before.position, expect, 1e-4));
        assert!(close(moved.target - before.target, expect, 1e-4));
        c.fly(Vec3::Y, 1.0, true);
        let up = c.camera().position - moved.position;
        assert!(close(up, Vec3::Y * FLY_SPEED * FAST_FACTOR * c.scene_radius(), 1e-4));
        let eye = c.eye();
        c.look(Vec2::new(50.0, -20.0));
        assert!(close(c.eye(), eye, 1e-4));
        // Looking right turns the view direction towards the old image right.
        let right = before.frame(1.0).right;
        let new_forward = (c.camera().target - c.eye()).normalize();
        assert!(new_forward.dot(right) > 0.1, "{new_forward}");
    }

    #[test]
    fn framing_fits_the_bounds_and_reset_returns_home() {
        let bounds = (Vec3::new(2.0, 0.0, -1.0), Vec3::new(3.0, 0.5, 0.0));
        for aspect in [0.5, 1.0, 2.0] {
            let mut c = CameraController::new(home(), BOUNDS);
            c.frame_bounds(bounds, aspect);
            let cam = c.camera();
            assert!(close(cam.target, 0.5 * (bounds.0 + bounds.1), 1e-6));
            let f = cam.frame(aspect);
            for i in 0..8 {
                let p = Vec3::new(
                    if i & 1 == 0 { bounds.0.x } else { bounds.1.x },
                    if i & 2 == 0 { bounds.0.y } else { bounds.1.y },
                    if i & 4 == 0 { bounds.0.z } else { bounds.1.z },
                );
                let (ndc, _) = f.project(p).expect("in front");
                assert!(ndc.abs().max_element() < 1.0, "corner {i} at {ndc} (aspect {aspect})");
            }
            c.frame_bounds((Vec3::INFINITY, Vec3::NEG_INFINITY), aspect);
            assert!(close(c.camera().target, cam.target, 0.0));
            c.set_fov_y_deg(500.0);
            assert_eq!(c.fov_y_deg(), FOV_RANGE_DEG.1);
            c.mode = CameraMode::Fly;
            c.reset();
            assert_eq!(c.camera(), home());
            assert_eq!(c.mode, CameraMode::Fly);
        }
        // The field of view changes without moving an untouched camera.
        let mut c = CameraController::new(home(), BOUNDS);
        c.set_fov_y_deg(25.0);
        assert_eq!(c.camera(), Camera { fov_y_deg: 25.0, ..home() });
    }

    #[test]
    fn dragged_points_follow_the_pointer_at_their_depth() {
        let cam = home();
        let view = Vec2::new(400.0, 300.0);
        let p = Vec3::new(0.5, 0.8, 1.0);
        let at = to_pixel(&cam, view.x, view.y, p);
        let delta = Vec2::new(-25.0, 40.0);
        let q = move_in_view_plane(&cam, view, p, delta);
        let f = cam.frame(view.x / view.y);
        assert!(((q - p).dot(f.forward)).abs() < 1e-5, "depth is kept");
        let now = to_pixel(&cam, view.x, view.y, q);
        assert!((now - (at + delta)).length() < 1e-2, "{now} vs {}", at + delta);
    }
}
