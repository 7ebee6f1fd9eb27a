//! Triangle meshes of the primitive solids the scene is built from.
//!
//! The same vertices serve the renderer (triangles) and the physics (convex
//! hulls of the vertices), so what the camera sees is what the fingers touch.

use glam::{DQuat, DVec3};

/// A solid primitive in its own frame, centred on the origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Primitive {
    /// Axis-aligned box with these half extents.
    Box { half: DVec3 },
    /// Cylinder along z.
    Cylinder { radius: f64, half_height: f64 },
    /// Ellipsoid with these semi-axes.
    Ellipsoid { radii: DVec3 },
    /// Octagonal prism along x whose radius tapers linearly from `radius_start`
    /// at `x = -half_length` to `radius_end` at `x = +half_length` (a carrot).
    Taper {
        half_length: f64,
        radius_start: f64,
        radius_end: f64,
    },
}

/// Segments around a round primitive; enough for a smooth silhouette at 640x480.
const ROUND_SEGMENTS: usize = 24;
/// Latitude rings of an ellipsoid.
const ELLIPSOID_RINGS: usize = 12;
/// Sides of a tapered prism.
const TAPER_SIDES: usize = 8;

/// Vertices and counter-clockwise (seen from outside) triangles.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriMesh {
    pub vertices: Vec<DVec3>,
    pub triangles: Vec<[u32; 3]>,
}

impl TriMesh {
    /// The mesh moved by `rotation` then `translation`.
    pub fn transformed(&self, rotation: DQuat, translation: DVec3) -> TriMesh {
        TriMesh {
            vertices: self
                .vertices
                .iter()
                .map(|v| rotation * *v + translation)
                .collect(),
            triangles: self.triangles.clone(),
        }
    }

    /// Half extents of the axis-aligned bounding box and its centre.
    pub fn aabb(&self) -> (DVec3, DVec3) {
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for v in &self.vertices {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
        ((hi + lo) * 0.5, (hi - lo) * 0.5)
    }
}

impl Primitive {
    /// Tessellate the primitive.
    pub fn mesh(&self) -> TriMesh {
        match *self {
            Primitive::Box { half } => box_mesh(half),
            Primitive::Cylinder {
                radius,
                half_height,
            } => cylinder_mesh(radius, half_height),
            Primitive::Ellipsoid { radii } => ellipsoid_mesh(radii),
            Primitive::Taper {
                half_length,
                radius_start,
                radius_end,
            } => taper_mesh(half_length, radius_start, radius_end),
        }
    }
}

fn box_mesh(h: DVec3) -> TriMesh {
    let vertices = (0..8)
        .map(|i| {
            DVec3::new(
                if i & 1 == 0 { -h.x } else { h.x },
                if i & 2 == 0 { -h.y } else { h.y },
                if i & 4 == 0 { -h.z } else { h.z },
            )
        })
        .collect();
    // Two triangles per face, wound counter-clockwise seen from outside.
    let triangles = vec![
        [0, 2, 3],
        [0, 3, 1], // -z
        [4, 5, 7],
        [4, 7, 6], // +z
        [0, 1, 5],
        [0, 5, 4], // -y
        [2, 6, 7],
        [2, 7, 3], // +y
        [0, 4, 6],
        [0, 6, 2], // -x
        [1, 3, 7],
        [1, 7, 5], // +x
    ];
    TriMesh {
        vertices,
        triangles,
    }
}

/// A prism between two rings (`ring(t)` gives the ring at end `t` = 0 or 1),
/// capped at both ends. Ring 0 is at the low end of the prism's axis.
fn capped_prism(
    n: usize,
    ring: impl Fn(usize, usize) -> DVec3,
    low: DVec3,
    high: DVec3,
) -> TriMesh {
    let mut vertices = Vec::with_capacity(2 * n + 2);
    for end in 0..2 {
        for i in 0..n {
            vertices.push(ring(end, i));
        }
    }
    vertices.push(low);
    vertices.push(high);
    let (c0, c1) = ((2 * n) as u32, (2 * n + 1) as u32);
    let mut triangles = Vec::with_capacity(4 * n);
    for i in 0..n {
        let j = (i + 1) % n;
        let (a0, b0, a1, b1) = (i as u32, j as u32, (n + i) as u32, (n + j) as u32);
        triangles.push([a0, b0, b1]);
        triangles.push([a0, b1, a1]);
        triangles.push([c0, b0, a0]);
        triangles.push([c1, a1, b1]);
    }
    TriMesh {
        vertices,
        triangles,
    }
}

fn cylinder_mesh(radius: f64, half_height: f64) -> TriMesh {
    let n = ROUND_SEGMENTS;
    capped_prism(
        n,
        |end, i| {
            let a = std::f64::consts::TAU * i as f64 / n as f64;
            let z = if end == 0 { -half_height } else { half_height };
            DVec3::new(radius * a.cos(), radius * a.sin(), z)
        },
        DVec3::new(0.0, 0.0, -half_height),
        DVec3::new(0.0, 0.0, half_height),
    )
}

fn taper_mesh(half_length: f64, radius_start: f64, radius_end: f64) -> TriMesh {
    let n = TAPER_SIDES;
    // Rings around x; the winding of `capped_prism` assumes the ring turns
    // counter-clockwise about the axis, so go y -> z.
    capped_prism(
        n,
        |end, i| {
            let a = std::f64::consts::TAU * i as f64 / n as f64;
            let (x, r) = if end == 0 {
                (-half_length, radius_start)
            } else {
                (half_length, radius_end)
            };
            DVec3::new(x, r * a.cos(), r * a.sin())
        },
        DVec3::new(-half_length, 0.0, 0.0),
        DVec3::new(half_length, 0.0, 0.0),
    )
}

fn ellipsoid_mesh(r: DVec3) -> TriMesh {
    let (n, m) = (ROUND_SEGMENTS, ELLIPSOID_RINGS);
    let mut vertices = vec![DVec3::new(0.0, 0.0, -r.z)];
    for k in 1..m {
        let phi = std::f64::consts::PI * k as f64 / m as f64 - std::f64::consts::FRAC_PI_2;
        for i in 0..n {
            let a = std::f64::consts::TAU * i as f64 / n as f64;
            vertices.push(DVec3::new(
                r.x * phi.cos() * a.cos(),
                r.y * phi.cos() * a.sin(),
                r.z * phi.sin(),
            ));
        }
    }
    vertices.push(DVec3::new(0.0, 0.0, r.z));
    let top = (vertices.len() - 1) as u32;
    let ring = |k: usize, i: usize| (1 + (k - 1) * n + i % n) as u32;
    let mut triangles = Vec::new();
    for i in 0..n {
        triangles.push([0, ring(1, i + 1), ring(1, i)]);
        triangles.push([top, ring(m - 1, i), ring(m - 1, i + 1)]);
    }
    for k in 1..m - 1 {
        for i in 0..n {
            triangles.push([ring(k, i), ring(k, i + 1), ring(k + 1, i + 1)]);
            triangles.push([ring(k, i), ring(k + 1, i + 1), ring(k + 1, i)]);
        }
    }
    TriMesh {
        vertices,
        triangles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every face normal of a convex primitive centred on the origin points
    /// away from the origin: the winding is outward.
    #[test]
    fn faces_wind_outward() {
        let prims = [
            Primitive::Box {
                half: DVec3::new(0.1, 0.2, 0.3),
            },
            Primitive::Cylinder {
                radius: 0.05,
                half_height: 0.02,
            },
            Primitive::Ellipsoid {
                radii: DVec3::new(0.05, 0.02, 0.03),
            },
            Primitive::Taper {
                half_length: 0.05,
                radius_start: 0.015,
                radius_end: 0.004,
            },
        ];
        for p in prims {
            let m = p.mesh();
            for t in &m.triangles {
                let [a, b, c] = t.map(|i| m.vertices[i as usize]);
                let n = (b - a).cross(c - a);
                let centre = (a + b + c) / 3.0;
                assert!(n.dot(centre) > 0.0, "{p:?}: inward face {t:?}");
            }
        }
    }

    #[test]
    fn aabb_matches_box() {
        let (c, h) = Primitive::Box {
            half: DVec3::new(0.1, 0.2, 0.3),
        }
        .mesh()
        .aabb();
        assert!(c.length() < 1e-12);
        assert!((h - DVec3::new(0.1, 0.2, 0.3)).length() < 1e-12);
    }
}
