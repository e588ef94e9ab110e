//! Procedural training shapes of the kinds the shipped network failed on
//! (issue 29): blocks with internal cavities whose walls are thinner than the
//! point spacing, drilled blocks, thin walls and trays, fins, rotors with
//! thin pitched blades, surfaces covered in bumps and pits finer than the
//! spacing, and sharp-edged CAD unions — each from a seed, at any size.
//!
//! A shape is constructive solid geometry of boxes, spheres and capped
//! cylinders: a union of solids minus a union of holes. Its surface is
//! sampled without a mesh: uniform points on every primitive's surface
//! (by area), kept where they lie on the result's boundary — on a solid and
//! outside every other solid and every hole, or on a hole and inside some
//! solid and no other hole — then thinned to blue noise by the same sample
//! elimination as the meshes ([`eliminate_to`]). Primitives that join
//! always overlap (never touch face to face), so no kept point lies inside.

use std::f64::consts::{PI, TAU};

use hybridpf_pointcloud::sampling::eliminate_to;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// The kinds of shape, one generator each.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Family {
    /// A block or ball with spherical and channel cavities inside, walls
    /// between them and to the outside down to 0.3 % of the shape.
    Cavities,
    /// A block or an L with through and blind holes, some near the edges.
    Drilled,
    /// Hollow boxes, open trays, tubes and plates with walls of 0.4–6 %.
    ThinWalls,
    /// A base with rows of thin fins or pins.
    Fins,
    /// A hub with thin pitched blades around it and a bore.
    Rotor,
    /// A ball or block covered in small bumps and pits (scales, rivets).
    Studded,
    /// A union of rotated boxes and cylinders minus a few: sharp edges.
    CadMix,
}

pub const FAMILIES: [Family; 7] = [
    Family::Cavities,
    Family::Drilled,
    Family::ThinWalls,
    Family::Fins,
    Family::Rotor,
    Family::Studded,
    Family::CadMix,
];

impl Family {
    pub fn name(self) -> &'static str {
        match self {
            Family::Cavities => "cavities",
            Family::Drilled => "drilled",
            Family::ThinWalls => "thin-walls",
            Family::Fins => "fins",
            Family::Rotor => "rotor",
            Family::Studded => "studded",
            Family::CadMix => "cad-mix",
        }
    }
}

/// Rows are the primitive's local axes (orthonormal).
type Frame = [[f64; 3]; 3];

const IDENTITY: Frame = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// Points closer than this to a primitive's surface do not count as inside it.
const INSIDE_MARGIN: f64 = 1e-9;

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Primitive {
    /// Half-extents along the frame's axes.
    Cuboid {
        centre: [f64; 3],
        frame: Frame,
        half: [f64; 3],
    },
    Sphere {
        centre: [f64; 3],
        radius: f64,
    },
    /// Capped; its axis is the frame's third row.
    Cylinder {
        centre: [f64; 3],
        frame: Frame,
        radius: f64,
        half_length: f64,
    },
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn local(frame: &Frame, centre: [f64; 3], p: [f64; 3]) -> [f64; 3] {
    let d = sub(p, centre);
    [dot(frame[0], d), dot(frame[1], d), dot(frame[2], d)]
}

fn world(frame: &Frame, centre: [f64; 3], l: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|a| centre[a] + l[0] * frame[0][a] + l[1] * frame[1][a] + l[2] * frame[2][a])
}

impl Primitive {
    fn area(&self) -> f64 {
        match *self {
            Primitive::Cuboid {
                half: [x, y, z], ..
            } => 8.0 * (x * y + y * z + z * x),
            Primitive::Sphere { radius, .. } => 4.0 * PI * radius * radius,
            Primitive::Cylinder {
                radius,
                half_length,
                ..
            } => 2.0 * PI * radius * (2.0 * half_length + radius),
        }
    }

    /// Strictly inside (farther than [`INSIDE_MARGIN`] from the surface).
    fn contains(&self, p: [f64; 3]) -> bool {
        match *self {
            Primitive::Cuboid {
                centre,
                frame,
                half,
            } => {
                let l = local(&frame, centre, p);
                (0..3).all(|a| l[a].abs() < half[a] - INSIDE_MARGIN)
            }
            Primitive::Sphere { centre, radius } => {
                let d = sub(p, centre);
                dot(d, d).sqrt() < radius - INSIDE_MARGIN
            }
            Primitive::Cylinder {
                centre,
                frame,
                radius,
                half_length,
            } => {
                let l = local(&frame, centre, p);
                (l[0] * l[0] + l[1] * l[1]).sqrt() < radius - INSIDE_MARGIN
                    && l[2].abs() < half_length - INSIDE_MARGIN
            }
        }
    }

    /// Signed distance to the surface (negative inside).
    fn signed_distance(&self, p: [f64; 3]) -> f64 {
        // Outside part: the length of the positive excesses; inside: the
        // largest (least negative) one.
        let combine = |q: &[f64]| {
            let outside = q.iter().map(|v| v.max(0.0).powi(2)).sum::<f64>().sqrt();
            let inside = q.iter().copied().fold(f64::NEG_INFINITY, f64::max).min(0.0);
            outside + inside
        };
        match *self {
            Primitive::Cuboid {
                centre,
                frame,
                half,
            } => {
                let l = local(&frame, centre, p);
                combine(&[0, 1, 2].map(|a| l[a].abs() - half[a]))
            }
            Primitive::Sphere { centre, radius } => {
                let d = sub(p, centre);
                dot(d, d).sqrt() - radius
            }
            Primitive::Cylinder {
                centre,
                frame,
                radius,
                half_length,
            } => {
                let l = local(&frame, centre, p);
                combine(&[
                    (l[0] * l[0] + l[1] * l[1]).sqrt() - radius,
                    l[2].abs() - half_length,
                ])
            }
        }
    }

    /// A point uniformly distributed over the surface.
    fn sample(&self, rng: &mut ChaCha8Rng) -> [f64; 3] {
        match *self {
            Primitive::Cuboid {
                centre,
                frame,
                half,
            } => {
                // A face pair by area, then a side.
                let areas = [half[1] * half[2], half[2] * half[0], half[0] * half[1]];
                let mut u = rng.random::<f64>() * (areas[0] + areas[1] + areas[2]);
                let mut axis = 0;
                while axis < 2 && u >= areas[axis] {
                    u -= areas[axis];
                    axis += 1;
                }
                let mut l = [0.0; 3];
                for (a, c) in l.iter_mut().enumerate() {
                    *c = if a == axis {
                        if rng.random::<bool>() {
                            half[a]
                        } else {
                            -half[a]
                        }
                    } else {
                        rng.random_range(-half[a]..=half[a])
                    };
                }
                world(&frame, centre, l)
            }
            Primitive::Sphere { centre, radius } => {
                let v = unit(rng);
                [0, 1, 2].map(|a| centre[a] + radius * v[a])
            }
            Primitive::Cylinder {
                centre,
                frame,
                radius,
                half_length,
            } => {
                let side = 2.0 * half_length;
                let l = if rng.random::<f64>() * (side + radius) < side {
                    let t = rng.random::<f64>() * TAU;
                    [
                        radius * t.cos(),
                        radius * t.sin(),
                        rng.random_range(-half_length..=half_length),
                    ]
                } else {
                    let t = rng.random::<f64>() * TAU;
                    let r = radius * rng.random::<f64>().sqrt();
                    let z = if rng.random::<bool>() {
                        half_length
                    } else {
                        -half_length
                    };
                    [r * t.cos(), r * t.sin(), z]
                };
                world(&frame, centre, l)
            }
        }
    }
}

fn unit(rng: &mut ChaCha8Rng) -> [f64; 3] {
    loop {
        let v: [f64; 3] = [0, 1, 2].map(|_| rng.sample(StandardNormal));
        let n = dot(v, v).sqrt();
        if n > 1e-9 {
            return v.map(|c| c / n);
        }
    }
}

/// A solid: the union of `solids` minus the union of `holes`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Csg {
    pub solids: Vec<Primitive>,
    pub holes: Vec<Primitive>,
}

/// Uniform candidates per output point before elimination (as for meshes).
const CANDIDATES_PER_POINT: usize = 5;

impl Csg {
    /// Is `p`, on the surface of primitive `source` (solids first, then
    /// holes), on the boundary of the result?
    fn on_boundary(&self, source: usize, p: [f64; 3]) -> bool {
        let in_other_solid = |skip: Option<usize>| {
            self.solids
                .iter()
                .enumerate()
                .any(|(i, s)| Some(i) != skip && s.contains(p))
        };
        let in_other_hole = |skip: Option<usize>| {
            self.holes
                .iter()
                .enumerate()
                .any(|(i, h)| Some(i) != skip && h.contains(p))
        };
        if source < self.solids.len() {
            !in_other_solid(Some(source)) && !in_other_hole(None)
        } else {
            in_other_solid(None) && !in_other_hole(Some(source - self.solids.len()))
        }
    }

    /// Signed distance to the result's surface (negative inside): exact
    /// away from where primitives meet, a bound near those edges (the
    /// usual max/min composition, which there reads a point nearer the
    /// surface than it is). Its magnitude is the
    /// point-to-surface distance that judges filtered clouds of these
    /// shapes, which have no mesh.
    pub fn signed_distance(&self, p: [f64; 3]) -> f64 {
        let solid = self
            .solids
            .iter()
            .map(|s| s.signed_distance(p))
            .fold(f64::INFINITY, f64::min);
        let hole = self
            .holes
            .iter()
            .map(|h| h.signed_distance(p))
            .fold(f64::INFINITY, f64::min);
        solid.max(-hole)
    }

    /// Uniform samples of the boundary: up to `n` points and the boundary's
    /// area (estimated from the share of candidates kept), drawing at most
    /// `attempts` candidates.
    fn sample_uniform(
        &self,
        n: usize,
        attempts: usize,
        rng: &mut ChaCha8Rng,
    ) -> (Vec<[f64; 3]>, f64) {
        let all: Vec<&Primitive> = self.solids.iter().chain(&self.holes).collect();
        let mut cumulative = Vec::with_capacity(all.len());
        let mut total = 0.0;
        for p in &all {
            total += p.area();
            cumulative.push(total);
        }
        let mut kept = Vec::with_capacity(n);
        let mut drawn = 0usize;
        while kept.len() < n && drawn < attempts {
            drawn += 1;
            let u = rng.random::<f64>() * total;
            let source = cumulative.partition_point(|&c| c <= u).min(all.len() - 1);
            let p = all[source].sample(rng);
            if self.on_boundary(source, p) {
                kept.push(p);
            }
        }
        let area = total * kept.len() as f64 / drawn.max(1) as f64;
        (kept, area)
    }

    /// Exactly `n` blue-noise points of the boundary (fewer only if almost
    /// none of it is left, which the generators avoid).
    pub fn sample_blue_noise(&self, n: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let want = n * CANDIDATES_PER_POINT;
        let (candidates, area) = self.sample_uniform(want, want * 50, &mut rng);
        eliminate_to(candidates, n, area)
    }
}

fn range(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    rng.random_range(lo..hi)
}

/// log-uniform in [lo, hi): as many thin as thick.
fn log_range(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    (lo.ln() + rng.random::<f64>() * (hi.ln() - lo.ln())).exp()
}

/// A random orthonormal frame.
fn random_frame(rng: &mut ChaCha8Rng) -> Frame {
    let a = unit(rng);
    let mut b = unit(rng);
    while dot(a, b).abs() > 0.95 {
        b = unit(rng);
    }
    let c = cross(a, b);
    let c = c.map(|x| x / dot(c, c).sqrt());
    [a, cross(c, a), c]
}

/// The frame whose third axis is the coordinate axis `axis`.
fn axis_frame(axis: usize) -> Frame {
    [
        IDENTITY[(axis + 1) % 3],
        IDENTITY[(axis + 2) % 3],
        IDENTITY[axis],
    ]
}

fn cuboid(centre: [f64; 3], half: [f64; 3]) -> Primitive {
    Primitive::Cuboid {
        centre,
        frame: IDENTITY,
        half,
    }
}

fn cylinder(centre: [f64; 3], axis: usize, radius: f64, half_length: f64) -> Primitive {
    Primitive::Cylinder {
        centre,
        frame: axis_frame(axis),
        radius,
        half_length,
    }
}

/// A point uniformly inside the box of half-extents `half` shrunk by `margin`.
fn inside(rng: &mut ChaCha8Rng, half: [f64; 3], margin: f64) -> [f64; 3] {
    half.map(|h| {
        let h = (h - margin).max(0.0);
        if h > 0.0 {
            rng.random_range(-h..=h)
        } else {
            0.0
        }
    })
}

/// The shape of `family` drawn from `rng`.
pub fn generate(family: Family, rng: &mut ChaCha8Rng) -> Csg {
    match family {
        Family::Cavities => cavities(rng),
        Family::Drilled => drilled(rng),
        Family::ThinWalls => thin_walls(rng),
        Family::Fins => fins(rng),
        Family::Rotor => rotor(rng),
        Family::Studded => studded(rng),
        Family::CadMix => cad_mix(rng),
    }
}

/// A ball of `radius` or a box of half-extents `half`, at the origin.
fn ball_or_block(ball: bool, radius: f64, half: [f64; 3]) -> Primitive {
    if ball {
        Primitive::Sphere {
            centre: [0.0; 3],
            radius,
        }
    } else {
        cuboid([0.0; 3], half)
    }
}

fn block_half(rng: &mut ChaCha8Rng) -> [f64; 3] {
    [0, 1, 2].map(|_| range(rng, 0.35, 1.0))
}

fn cavities(rng: &mut ChaCha8Rng) -> Csg {
    let mut csg = Csg::default();
    let ball = rng.random::<f64>() < 0.3;
    let half = if ball { [0.9; 3] } else { block_half(rng) };
    csg.solids.push(ball_or_block(ball, 1.0, half));
    let count = rng.random_range(3..40);
    let smallest = half.iter().copied().fold(f64::INFINITY, f64::min);
    for _ in 0..count {
        // The wall to the outside: log-uniform from 0.3 % to 8 % of the shape.
        let wall = log_range(rng, 0.003, 0.08);
        let radius = log_range(rng, 0.03, (0.45 * smallest).max(0.04));
        let margin = radius + wall;
        let centre = if ball {
            let v = unit(rng);
            let r = rng.random::<f64>().cbrt() * (1.0 - margin).max(0.0);
            v.map(|c| c * r)
        } else {
            inside(rng, half, margin)
        };
        if rng.random::<f64>() < 0.75 {
            csg.holes.push(Primitive::Sphere { centre, radius });
        } else {
            // An internal channel, kept inside the block.
            let axis = rng.random_range(0..3);
            let length = (half[axis] - wall - (centre[axis]).abs()).max(radius);
            csg.holes.push(cylinder(centre, axis, radius * 0.5, length));
        }
    }
    csg
}

fn drilled(rng: &mut ChaCha8Rng) -> Csg {
    let mut csg = Csg::default();
    let half = block_half(rng);
    csg.solids.push(cuboid([0.0; 3], half));
    if rng.random::<f64>() < 0.4 {
        // An L: a second block standing on one end, overlapping the first.
        let up = [half[0] * 0.35, half[1], half[2] * range(rng, 0.8, 1.6)];
        csg.solids
            .push(cuboid([half[0] - up[0], 0.0, up[2] - half[2] * 0.9], up));
    }
    for _ in 0..rng.random_range(1..14) {
        let axis = rng.random_range(0..3);
        let radius = log_range(rng, 0.01, 0.2);
        let mut centre = inside(rng, half, radius * 0.5);
        let blind = rng.random::<f64>() < 0.3;
        let length = if blind {
            // From one face, ending inside.
            let depth = range(rng, 0.2, 1.4) * half[axis];
            centre[axis] = half[axis] - depth / 2.0 + 0.05;
            depth / 2.0 + 0.05
        } else {
            centre[axis] = 0.0;
            half[axis] * 3.0
        };
        csg.holes.push(cylinder(centre, axis, radius, length));
        if rng.random::<f64>() < 0.2 {
            // A counterbore around it.
            let mut c = centre;
            c[axis] = half[axis];
            csg.holes
                .push(cylinder(c, axis, radius * 1.7, range(rng, 0.03, 0.15)));
        }
    }
    csg
}

fn thin_walls(rng: &mut ChaCha8Rng) -> Csg {
    let mut csg = Csg::default();
    let wall = log_range(rng, 0.004, 0.06);
    match rng.random_range(0..4) {
        0 | 1 => {
            // A hollow box, or a tray open at the top (the hole leaves through it).
            let half = block_half(rng);
            csg.solids.push(cuboid([0.0; 3], half));
            let open = rng.random::<bool>();
            let inner = [
                half[0] - wall,
                half[1] - wall,
                if open { half[2] } else { half[2] - wall },
            ];
            let centre = [0.0, 0.0, if open { wall + 0.02 } else { 0.0 }];
            csg.holes.push(cuboid(centre, inner));
            if rng.random::<bool>() {
                // An inner partition wall, as thin.
                let x = range(rng, -0.6, 0.6) * half[0];
                csg.solids.push(cuboid(
                    [x, 0.0, 0.0],
                    [wall / 2.0, half[1] - wall / 2.0, half[2] - wall / 2.0],
                ));
            }
        }
        2 => {
            // A tube, open at both ends.
            let radius = range(rng, 0.2, 0.8);
            let half_length = range(rng, 0.3, 1.0);
            csg.solids.push(cylinder([0.0; 3], 2, radius, half_length));
            csg.holes
                .push(cylinder([0.0; 3], 2, radius - wall, half_length + 0.1));
        }
        _ => {
            // A plate, sometimes bent: two plates at an angle, overlapping.
            let half = [range(rng, 0.4, 1.0), range(rng, 0.3, 1.0), wall / 2.0];
            csg.solids.push(cuboid([0.0; 3], half));
            if rng.random::<bool>() {
                let angle = range(rng, 0.3, 2.0);
                let frame: Frame = [
                    [angle.cos(), 0.0, angle.sin()],
                    [0.0, 1.0, 0.0],
                    [-angle.sin(), 0.0, angle.cos()],
                ];
                let reach = half[0] * range(rng, 0.5, 1.0);
                let centre = [
                    half[0] - wall + reach * angle.cos(),
                    0.0,
                    reach * angle.sin(),
                ];
                csg.solids.push(Primitive::Cuboid {
                    centre,
                    frame,
                    half: [reach + wall, half[1], wall / 2.0],
                });
            }
        }
    }
    csg
}

fn fins(rng: &mut ChaCha8Rng) -> Csg {
    let mut csg = Csg::default();
    let half = [
        range(rng, 0.5, 1.0),
        range(rng, 0.4, 1.0),
        range(rng, 0.05, 0.3),
    ];
    csg.solids.push(cuboid([0.0; 3], half));
    let count = rng.random_range(3..24);
    let height = range(rng, 0.15, 0.9);
    let embed = 0.03;
    let pins = rng.random::<f64>() < 0.3;
    let thickness = log_range(rng, 0.004, 0.05);
    for i in 0..count {
        let x = -half[0] + (i as f64 + 0.5) * 2.0 * half[0] / count as f64;
        let z = half[2] + height / 2.0 - embed;
        if pins {
            for j in 0..count.min(10) {
                let y = -half[1] + (j as f64 + 0.5) * 2.0 * half[1] / count.min(10) as f64;
                csg.solids
                    .push(cylinder([x, y, z], 2, thickness, height / 2.0));
            }
        } else {
            let span = half[1] * range(rng, 0.5, 1.0);
            csg.solids
                .push(cuboid([x, 0.0, z], [thickness / 2.0, span, height / 2.0]));
        }
    }
    csg
}

fn rotor(rng: &mut ChaCha8Rng) -> Csg {
    let mut csg = Csg::default();
    let hub = range(rng, 0.12, 0.35);
    let hub_half = range(rng, 0.08, 0.3);
    csg.solids.push(cylinder([0.0; 3], 2, hub, hub_half));
    let count = rng.random_range(3..17);
    let length = range(rng, 0.5, 0.9);
    let chord = range(rng, 0.6, 1.8) * hub_half;
    let thickness = log_range(rng, 0.004, 0.04);
    let pitch = range(rng, 0.15, 1.1);
    for i in 0..count {
        let phi = TAU * i as f64 / count as f64;
        let radial = [phi.cos(), phi.sin(), 0.0];
        let tangent = [-phi.sin(), phi.cos(), 0.0];
        // The chord's direction turned about the radial axis by the pitch.
        let chord_axis =
            [0, 1, 2].map(|a| tangent[a] * pitch.cos() + [0.0, 0.0, 1.0][a] * pitch.sin());
        let normal = cross(radial, chord_axis);
        let reach = hub * 0.8 + length / 2.0;
        csg.solids.push(Primitive::Cuboid {
            centre: radial.map(|c| c * reach),
            frame: [radial, chord_axis, normal],
            half: [length / 2.0 + hub * 0.2, chord / 2.0, thickness / 2.0],
        });
    }
    if rng.random::<f64>() < 0.7 {
        csg.holes.push(cylinder(
            [0.0; 3],
            2,
            hub * range(rng, 0.2, 0.6),
            hub_half + 0.1,
        ));
    }
    csg
}

fn studded(rng: &mut ChaCha8Rng) -> Csg {
    let mut csg = Csg::default();
    let ball = rng.random::<bool>();
    let half = block_half(rng);
    csg.solids.push(ball_or_block(ball, 0.8, half));
    let base = csg.solids[0];
    let count = rng.random_range(40..400);
    let size = log_range(rng, 0.005, 0.05);
    let pits = rng.random::<f64>() * 0.5;
    for _ in 0..count {
        let at = base.sample(rng);
        let radius = size * range(rng, 0.6, 1.4);
        let bump = if rng.random::<f64>() < 0.6 {
            Primitive::Sphere { centre: at, radius }
        } else {
            let mut frame = random_frame(rng);
            // Rivet-like: axis along the outward direction of a ball.
            if ball {
                let n = at.map(|c| c / 0.8);
                let t = cross(n, frame[0]);
                let t = t.map(|c| c / dot(t, t).sqrt().max(1e-12));
                frame = [cross(t, n), t, n];
            }
            Primitive::Cylinder {
                centre: at,
                frame,
                radius,
                half_length: radius * range(rng, 0.4, 1.2),
            }
        };
        if rng.random::<f64>() < pits {
            csg.holes.push(bump);
        } else {
            csg.solids.push(bump);
        }
    }
    csg
}

fn cad_mix(rng: &mut ChaCha8Rng) -> Csg {
    let mut csg = Csg::default();
    for _ in 0..rng.random_range(2..7) {
        let centre = [0, 1, 2].map(|_| range(rng, -0.35, 0.35));
        let frame = if rng.random::<bool>() {
            IDENTITY
        } else {
            random_frame(rng)
        };
        csg.solids.push(if rng.random::<f64>() < 0.6 {
            Primitive::Cuboid {
                centre,
                frame,
                half: [0, 1, 2].map(|_| log_range(rng, 0.03, 0.6)),
            }
        } else {
            Primitive::Cylinder {
                centre,
                frame,
                radius: log_range(rng, 0.03, 0.5),
                half_length: range(rng, 0.1, 0.6),
            }
        });
    }
    for _ in 0..rng.random_range(0..4) {
        let centre = [0, 1, 2].map(|_| range(rng, -0.4, 0.4));
        let frame = if rng.random::<bool>() {
            IDENTITY
        } else {
            random_frame(rng)
        };
        csg.holes.push(if rng.random::<bool>() {
            Primitive::Cylinder {
                centre,
                frame,
                radius: log_range(rng, 0.02, 0.2),
                half_length: 1.5,
            }
        } else {
            Primitive::Cuboid {
                centre,
                frame,
                half: [0, 1, 2].map(|_| log_range(rng, 0.02, 0.3)),
            }
        });
    }
    csg
}

/// The procedural shape number `index` of a pool: families in turn, each
/// drawn from its own seed, redrawn while almost none of its surface is left
/// (a hole that swallowed the solid). Its name says what it is.
pub fn pool_shape(index: usize, pool_seed: u64) -> (String, Csg) {
    let (family, csg) = draw(index, pool_seed, |attempt| ((index as u64) << 8) | attempt);
    (format!("proc-{}-{index}", family.name()), csg)
}

/// Seed of the held-out procedural shapes ([`held_out_shape`]).
const HELD_OUT_SEED: u64 = 0x29_7a1d;

/// The held-out procedural shape number `index`, for validation: families
/// in turn as in a pool, drawn from random streams counted down from the
/// last, which no pool draws from (a pool's shape `i` uses streams
/// `i·256 + attempt`, far below them for any pool size a run can hold),
/// whatever the pool's seed.
pub fn held_out_shape(index: usize) -> (String, Csg) {
    let (family, csg) = draw(index, HELD_OUT_SEED, |attempt| {
        u64::MAX - (((index as u64) << 8) | attempt)
    });
    (format!("held-{}-{index}", family.name()), csg)
}

/// Shape `index`'s family, drawn from `seed` on `stream(attempt)` until a
/// draw leaves a surface.
fn draw(index: usize, seed: u64, stream: impl Fn(u64) -> u64) -> (Family, Csg) {
    let family = FAMILIES[index % FAMILIES.len()];
    for attempt in 0u64.. {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream(attempt));
        let csg = generate(family, &mut rng);
        let mut probe = ChaCha8Rng::seed_from_u64(attempt);
        let (kept, _) = csg.sample_uniform(200, 4_000, &mut probe);
        if kept.len() == 200 {
            return (family, csg);
        }
    }
    unreachable!("some attempt leaves a surface")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn box_at(centre: [f64; 3], half: [f64; 3]) -> Primitive {
        cuboid(centre, half)
    }

    #[test]
    fn signed_distance_of_a_box_minus_a_ball() {
        let csg = Csg {
            solids: vec![box_at([0.0; 3], [1.0, 1.0, 1.0])],
            holes: vec![Primitive::Sphere {
                centre: [0.0; 3],
                radius: 0.5,
            }],
        };
        let cases = [
            ([2.0, 0.0, 0.0], 1.0),         // outside a face
            ([2.0, 2.0, 1.0], 2f64.sqrt()), // outside an edge
            ([0.9, 0.0, 0.0], -0.1),        // in the wall, near the outside
            ([0.6, 0.0, 0.0], -0.1),        // in the wall, near the cavity
            ([0.0, 0.0, 0.2], 0.3),         // in the cavity
        ];
        for (p, want) in cases {
            let got = csg.signed_distance(p);
            assert!((got - want).abs() < 1e-12, "{p:?}: {got} against {want}");
        }
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let frame = random_frame(&mut rng);
        let cylinder = Primitive::Cylinder {
            centre: [0.0; 3],
            frame,
            radius: 0.2,
            half_length: 0.5,
        };
        for _ in 0..200 {
            assert!(cylinder.signed_distance(cylinder.sample(&mut rng)).abs() < 1e-12);
        }
    }

    #[test]
    fn primitive_samples_lie_on_their_surfaces() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let frame = random_frame(&mut rng);
        let prims = [
            Primitive::Cuboid {
                centre: [0.1, 0.2, 0.3],
                frame,
                half: [0.3, 0.2, 0.1],
            },
            Primitive::Sphere {
                centre: [0.0, 0.1, 0.0],
                radius: 0.4,
            },
            Primitive::Cylinder {
                centre: [0.0; 3],
                frame,
                radius: 0.2,
                half_length: 0.5,
            },
        ];
        for p in prims {
            for _ in 0..500 {
                let x = p.sample(&mut rng);
                // On the surface: not strictly inside, but inside once grown.
                assert!(!p.contains(x));
                let grown = match p {
                    Primitive::Cuboid {
                        centre,
                        frame,
                        half,
                    } => Primitive::Cuboid {
                        centre,
                        frame,
                        half: half.map(|h| h + 1e-6),
                    },
                    Primitive::Sphere { centre, radius } => Primitive::Sphere {
                        centre,
                        radius: radius + 1e-6,
                    },
                    Primitive::Cylinder {
                        centre,
                        frame,
                        radius,
                        half_length,
                    } => Primitive::Cylinder {
                        centre,
                        frame,
                        radius: radius + 1e-6,
                        half_length: half_length + 1e-6,
                    },
                };
                assert!(grown.contains(x), "{p:?} {x:?}");
            }
        }
    }

    #[test]
    fn a_cavity_keeps_its_inner_surface_and_nothing_inside() {
        // A cube of side 2 with a ball of radius 0.5 hollowed out: area 24 + π.
        let csg = Csg {
            solids: vec![box_at([0.0; 3], [1.0; 3])],
            holes: vec![Primitive::Sphere {
                centre: [0.0; 3],
                radius: 0.5,
            }],
        };
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (points, area) = csg.sample_uniform(20_000, 1_000_000, &mut rng);
        assert_eq!(points.len(), 20_000);
        assert!((area - (24.0 + PI)).abs() < 0.05 * (24.0 + PI), "{area}");
        let inner = points
            .iter()
            .filter(|p| (dot(**p, **p).sqrt() - 0.5).abs() < 1e-9)
            .count();
        let share = inner as f64 / points.len() as f64;
        assert!((share - PI / (24.0 + PI)).abs() < 0.02, "{share}");
        // Every point is on the cube's faces or the ball's sphere.
        for p in &points {
            let on_cube = p.iter().any(|c| (c.abs() - 1.0).abs() < 1e-9);
            let on_ball = (dot(*p, *p).sqrt() - 0.5).abs() < 1e-9;
            assert!(on_cube || on_ball, "{p:?}");
        }
    }

    #[test]
    fn a_union_drops_the_overlap_and_a_through_hole_cuts_both_faces() {
        // Two overlapping boxes: nothing of either inside the other.
        let a = box_at([0.0; 3], [0.5; 3]);
        let b = box_at([0.6, 0.0, 0.0], [0.5; 3]);
        let hole = cylinder([0.0; 3], 2, 0.2, 2.0);
        let csg = Csg {
            solids: vec![a, b],
            holes: vec![hole],
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (points, _) = csg.sample_uniform(20_000, 1_000_000, &mut rng);
        let on_bore = |p: &[f64; 3]| ((p[0] * p[0] + p[1] * p[1]).sqrt() - 0.2).abs() < 1e-9;
        for p in &points {
            assert!(!hole.contains(*p));
            // A face point is inside neither box; a bore point is inside
            // the solid, between its faces z = ±0.5.
            if on_bore(p) {
                assert!(p[2].abs() <= 0.5 + 1e-9, "{p:?}");
            } else {
                assert!(!a.contains(*p) && !b.contains(*p), "{p:?}");
            }
        }
        let bore: Vec<_> = points.iter().filter(|p| on_bore(p)).collect();
        // Its share of the area: 2π·0.2·1 of 2.2·2 + 4·2.2·1 + 2·1·1 − 2·π·0.04 (+ bore).
        assert!(bore.len() > 1000, "{}", bore.len());
    }

    #[test]
    fn held_out_shapes_are_none_of_a_pools() {
        // Even a pool drawn from the held-out seed: the streams differ.
        let pool: Vec<Csg> = (0..63).map(|i| pool_shape(i, HELD_OUT_SEED).1).collect();
        for index in 0..14 {
            let (name, csg) = held_out_shape(index);
            let family = FAMILIES[index % FAMILIES.len()].name();
            assert_eq!(name, format!("held-{family}-{index}"));
            assert!(!pool.contains(&csg), "{name} is in the pool");
            assert_eq!(held_out_shape(index).1, csg, "{name} is redrawn the same");
        }
    }

    #[test]
    fn every_family_makes_a_full_blue_noise_cloud_reproducibly() {
        for index in 0..FAMILIES.len() {
            let (name, csg) = pool_shape(index, 7);
            assert!(name.starts_with("proc-"));
            let points = csg.sample_blue_noise(2_000, 5);
            assert_eq!(points.len(), 2_000, "{name}");
            assert_eq!(points, pool_shape(index, 7).1.sample_blue_noise(2_000, 5));
            assert!(
                points
                    .iter()
                    .flatten()
                    .all(|c| c.is_finite() && c.abs() < 3.0)
            );
        }
    }
}
