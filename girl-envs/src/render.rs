//! A ray-cast camera over a rapier collider set (parry3d ray casts, Lambert shading).
//!
//! Every collider is drawn with the [`Material`] packed into its `user_data`; a ray that hits
//! nothing, or hits a collider whose material is marked `background`, is a background pixel.
//! Frames are RGB, row 0 at the top (the camera's `up` points to row 0).

use parry3d::math::{Pose, Vector};
use parry3d::query::Ray;
use parry3d::shape::Shape;
use rapier3d::geometry::ColliderSet;

/// How a collider looks, packed into its `user_data` with [`Material::pack`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Material {
    /// Base colour.
    pub rgb: [u8; 3],
    /// A background surface (floor, table): distractors replace it.
    pub background: bool,
    /// A checkerboard on the surface (0.25 m squares in the two world axes it spans).
    pub checker: bool,
    /// Not drawn at all.
    pub hidden: bool,
}

const BG_BIT: u128 = 1 << 24;
const CHECKER_BIT: u128 = 1 << 25;
const HIDDEN_BIT: u128 = 1 << 26;
const SET_BIT: u128 = 1 << 27;

impl Material {
    /// A plain coloured material.
    pub const fn rgb(r: u8, g: u8, b: u8) -> Self {
        Self {
            rgb: [r, g, b],
            background: false,
            checker: false,
            hidden: false,
        }
    }

    /// This material, marked as background.
    pub const fn background(mut self) -> Self {
        self.background = true;
        self
    }

    /// This material with a checkerboard.
    pub const fn checker(mut self) -> Self {
        self.checker = true;
        self
    }

    /// An invisible material (for colliders that only exist for physics).
    pub const fn hidden() -> Self {
        Self {
            rgb: [0, 0, 0],
            background: false,
            checker: false,
            hidden: true,
        }
    }

    /// Packs the material into a collider's `user_data`.
    pub const fn pack(self) -> u128 {
        let mut v = (self.rgb[0] as u128)
            | ((self.rgb[1] as u128) << 8)
            | ((self.rgb[2] as u128) << 16)
            | SET_BIT;
        if self.background {
            v |= BG_BIT;
        }
        if self.checker {
            v |= CHECKER_BIT;
        }
        if self.hidden {
            v |= HIDDEN_BIT;
        }
        v
    }

    /// Unpacks a collider's `user_data`; a collider that never had a material is mid grey.
    pub const fn unpack(v: u128) -> Self {
        if v & SET_BIT == 0 {
            return Self::rgb(128, 128, 128);
        }
        Self {
            rgb: [
                (v & 0xff) as u8,
                ((v >> 8) & 0xff) as u8,
                ((v >> 16) & 0xff) as u8,
            ],
            background: v & BG_BIT != 0,
            checker: v & CHECKER_BIT != 0,
            hidden: v & HIDDEN_BIT != 0,
        }
    }
}

/// A pinhole camera.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// Where the camera is.
    pub eye: Vector,
    /// The point it looks at.
    pub target: Vector,
    /// Roughly which way is up in the frame (row 0).
    pub up: Vector,
    /// Vertical field of view in degrees.
    pub fovy_deg: f32,
}

/// One rendered frame with its background mask.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Frame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `height × width × 3` RGB bytes, row 0 at the top.
    pub rgb: Vec<u8>,
    /// `height × width` flags: true where the pixel shows background.
    pub background: Vec<bool>,
}

struct Item<'a> {
    shape: &'a dyn Shape,
    pose: Pose,
    center: Vector,
    radius2: f32,
    radius: f32,
    material: Material,
}

const CHECKER_SIZE: f32 = 0.25;

/// The task's own background colour at a pixel: a vertical sky gradient.
pub fn sky(row: usize, height: usize) -> [u8; 3] {
    let t = row as f32 / height.max(1) as f32;
    let top = [70.0, 110.0, 160.0];
    let bottom = [20.0, 40.0, 70.0];
    let mut c = [0u8; 3];
    for i in 0..3 {
        c[i] = (top[i] * (1.0 - t) + bottom[i] * t) as u8;
    }
    c
}

/// Renders every visible collider of `colliders` from `cam` into `frame` (resized to
/// `width × height`). Background pixels get the [`sky`] colour and are flagged in the mask.
pub fn render(
    colliders: &ColliderSet,
    cam: &Camera,
    width: usize,
    height: usize,
    frame: &mut Frame,
) {
    let items: Vec<Item<'_>> = colliders
        .iter()
        .filter_map(|(_, c)| {
            let material = Material::unpack(c.user_data);
            if material.hidden {
                return None;
            }
            let pose = *c.position();
            let bs = c.shape().compute_bounding_sphere(&pose);
            let r = bs.radius();
            Some(Item {
                shape: c.shape(),
                pose,
                center: bs.center(),
                radius2: r * r,
                radius: r,
                material,
            })
        })
        .collect();

    frame.width = width;
    frame.height = height;
    frame.rgb.resize(width * height * 3, 0);
    frame.background.resize(width * height, false);

    let fwd = (cam.target - cam.eye).normalize();
    let right = fwd.cross(cam.up).normalize();
    let up = right.cross(fwd);
    let tan = (cam.fovy_deg.to_radians() * 0.5).tan();
    let aspect = width as f32 / height as f32;
    let light = Vector::new(0.35, 0.8, 0.5).normalize();

    for row in 0..height {
        let ny = (1.0 - 2.0 * (row as f32 + 0.5) / height as f32) * tan;
        for col in 0..width {
            let nx = (2.0 * (col as f32 + 0.5) / width as f32 - 1.0) * tan * aspect;
            let dir = (fwd + right * nx + up * ny).normalize();
            let ray = Ray::new(cam.eye, dir);
            let mut best = f32::MAX;
            let mut hit: Option<(usize, Vector)> = None;
            for (k, it) in items.iter().enumerate() {
                let oc = it.center - cam.eye;
                let tca = oc.dot(dir);
                if tca + it.radius < 0.0 || tca - it.radius > best {
                    continue;
                }
                if oc.length_squared() - tca * tca > it.radius2 {
                    continue;
                }
                if let Some(x) = it.shape.cast_ray_and_get_normal(&it.pose, &ray, best, true) {
                    if x.time_of_impact < best {
                        best = x.time_of_impact;
                        hit = Some((k, x.normal));
                    }
                }
            }
            let px = row * width + col;
            let (color, is_bg) = match hit {
                None => (sky(row, height), true),
                Some((k, n)) => {
                    let m = items[k].material;
                    let n = if n.dot(dir) > 0.0 { -n } else { n };
                    let lambert = n.dot(light).max(0.0);
                    let mut shade = 0.35 + 0.65 * lambert;
                    if m.checker {
                        // Checker in the two world axes the surface spans (by its normal).
                        let p = cam.eye + dir * best;
                        let a = n.abs();
                        let (u, v) = if a.y >= a.x && a.y >= a.z {
                            (p.x, p.z)
                        } else if a.z >= a.x {
                            (p.x, p.y)
                        } else {
                            (p.y, p.z)
                        };
                        let cx = (u / CHECKER_SIZE).floor() as i64;
                        let cz = (v / CHECKER_SIZE).floor() as i64;
                        if (cx + cz).rem_euclid(2) == 1 {
                            shade *= 0.7;
                        }
                    }
                    let c = m.rgb.map(|v| (f32::from(v) * shade).min(255.0) as u8);
                    (c, m.background)
                }
            };
            frame.rgb[px * 3..px * 3 + 3].copy_from_slice(&color);
            frame.background[px] = is_bg;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rapier3d::prelude::ColliderBuilder;

    #[test]
    fn material_round_trips_through_user_data() {
        for m in [
            Material::rgb(1, 2, 3),
            Material::rgb(200, 10, 0).background().checker(),
            Material::hidden(),
        ] {
            assert_eq!(Material::unpack(m.pack()), m);
        }
        assert_eq!(Material::unpack(0), Material::rgb(128, 128, 128));
    }

    #[test]
    fn an_object_above_the_camera_axis_appears_in_the_top_rows() {
        let mut set = ColliderSet::new();
        set.insert(
            ColliderBuilder::ball(0.2)
                .translation(Vector::new(0.0, 0.5, 0.0))
                .user_data(Material::rgb(255, 0, 0).pack()),
        );
        let cam = Camera {
            eye: Vector::new(0.0, 0.0, 3.0),
            target: Vector::ZERO,
            up: Vector::Y,
            fovy_deg: 45.0,
        };
        let mut f = Frame::default();
        render(&set, &cam, 32, 32, &mut f);
        let red_rows: Vec<usize> = (0..32)
            .filter(|r| (0..32).any(|c| !f.background[r * 32 + c]))
            .collect();
        assert!(!red_rows.is_empty());
        assert!(red_rows.iter().all(|r| *r < 16), "rows {red_rows:?}");
        // Row 0 is the top: the sky gradient is brighter there.
        assert!(f.rgb[2] > f.rgb[31 * 32 * 3 + 2]);
    }
}
