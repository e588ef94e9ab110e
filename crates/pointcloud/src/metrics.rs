//! The field's evaluation metrics, computed exactly (model-spec §6.1–6.3).
//!
//! * Chamfer distance: both clouds normalised with the clean cloud's
//!   bounding-box centre and largest radius; squared distances; mean in each
//!   direction; the two means summed (PyTorch3D `chamfer_distance` defaults).
//! * P2M: the mesh normalised by its own vertices, the prediction with the same
//!   transform; mean point→nearest-triangle squared distance plus mean
//!   triangle→nearest-point squared distance (PyTorch3D
//!   `point_mesh_face_distance` with `min_triangle_area = 0`).
//!
//! Both return raw values; tables report them ×10⁴.

use rayon::prelude::*;

use crate::cloud::UnitSphere;
use crate::mesh::{TriangleMesh, cross, dot, sub};
use crate::neighbours::KdIndex;

/// Chamfer distance between a prediction and the clean reference cloud.
/// `None` if either cloud is empty.
pub fn chamfer_distance(prediction: &[[f64; 3]], clean: &[[f64; 3]]) -> Option<f64> {
    if prediction.is_empty() {
        return None;
    }
    let sphere = UnitSphere::of(clean)?;
    let g = sphere.apply_all(prediction);
    let r = sphere.apply_all(clean);
    Some(mean_nearest_dist2(&g, &r) + mean_nearest_dist2(&r, &g))
}

/// Mean over `queries` of the squared distance to the nearest point of `targets`.
fn mean_nearest_dist2(queries: &[[f64; 3]], targets: &[[f64; 3]]) -> f64 {
    let index = KdIndex::new(targets);
    let sum: f64 = queries
        .par_iter()
        .map(|q| index.nearest(q).map_or(0.0, |n| n.dist2))
        .sum();
    sum / queries.len() as f64
}

/// Bidirectional point-to-mesh distance. `None` if the prediction is empty or
/// the mesh has no triangles.
pub fn point_to_mesh(prediction: &[[f64; 3]], mesh: &TriangleMesh) -> Option<f64> {
    if prediction.is_empty() || mesh.triangles.is_empty() {
        return None;
    }
    let sphere = UnitSphere::of(&mesh.vertices)?;
    let points = sphere.apply_all(prediction);
    let vertices = sphere.apply_all(&mesh.vertices);
    let triangles: Vec<[[f64; 3]; 3]> = mesh
        .triangles
        .iter()
        .map(|t| {
            [
                vertices[t[0] as usize],
                vertices[t[1] as usize],
                vertices[t[2] as usize],
            ]
        })
        .collect();

    let bvh = Bvh::new(&triangles);
    let point_term: f64 = points
        .par_iter()
        .map(|p| bvh.nearest_dist2(p, &triangles))
        .sum::<f64>()
        / points.len() as f64;

    let index = KdIndex::new(&points);
    let face_term: f64 = triangles
        .par_iter()
        .map(|t| nearest_point_dist2(t, &points, &index))
        .sum::<f64>()
        / triangles.len() as f64;
    Some(point_term + face_term)
}

/// Squared distance from the triangle to its nearest point of the cloud.
/// The nearest point to the centroid c gives an upper bound u; any point closer
/// than √u to the triangle lies within √u + R of c (R = largest corner distance
/// from c), so only that ball needs an exact check.
fn nearest_point_dist2(t: &[[f64; 3]; 3], points: &[[f64; 3]], index: &KdIndex) -> f64 {
    let c = [
        (t[0][0] + t[1][0] + t[2][0]) / 3.0,
        (t[0][1] + t[1][1] + t[2][1]) / 3.0,
        (t[0][2] + t[1][2] + t[2][2]) / 3.0,
    ];
    let radius = t
        .iter()
        .map(|v| crate::cloud::dist2(v, &c))
        .fold(0.0, f64::max)
        .sqrt();
    let Some(first) = index.nearest(&c) else {
        return 0.0;
    };
    let mut best = point_triangle_dist2(&points[first.index], t);
    let reach = best.sqrt() + radius;
    for nb in index.within_dist2(&c, reach * reach * (1.0 + 1e-9)) {
        best = best.min(point_triangle_dist2(&points[nb.index], t));
    }
    best
}

/// Exact squared distance from `p` to the triangle `t` (Ericson, "Real-Time
/// Collision Detection", §5.1.5). A zero-area triangle is measured by its
/// edges, as PyTorch3D does.
pub fn point_triangle_dist2(p: &[f64; 3], t: &[[f64; 3]; 3]) -> f64 {
    let [a, b, c] = t;
    let ab = sub(b, a);
    let ac = sub(c, a);
    let n = cross(&ab, &ac);
    if dot(&n, &n) == 0.0 {
        return segment_dist2(p, a, b)
            .min(segment_dist2(p, b, c))
            .min(segment_dist2(p, a, c));
    }
    let ap = sub(p, a);
    let d1 = dot(&ab, &ap);
    let d2 = dot(&ac, &ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return dot(&ap, &ap);
    }
    let bp = sub(p, b);
    let d3 = dot(&ab, &bp);
    let d4 = dot(&ac, &bp);
    if d3 >= 0.0 && d4 <= d3 {
        return dot(&bp, &bp);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return dist2_to(p, &[a[0] + v * ab[0], a[1] + v * ab[1], a[2] + v * ab[2]]);
    }
    let cp = sub(p, c);
    let d5 = dot(&ab, &cp);
    let d6 = dot(&ac, &cp);
    if d6 >= 0.0 && d5 <= d6 {
        return dot(&cp, &cp);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return dist2_to(p, &[a[0] + w * ac[0], a[1] + w * ac[1], a[2] + w * ac[2]]);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        let bc = sub(c, b);
        return dist2_to(p, &[b[0] + w * bc[0], b[1] + w * bc[1], b[2] + w * bc[2]]);
    }
    // Inside the face region: distance to the plane.
    let pn = dot(&ap, &n);
    pn * pn / dot(&n, &n)
}

fn segment_dist2(p: &[f64; 3], a: &[f64; 3], b: &[f64; 3]) -> f64 {
    let ab = sub(b, a);
    let len2 = dot(&ab, &ab);
    let t = if len2 > 0.0 {
        (dot(&sub(p, a), &ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    dist2_to(p, &[a[0] + t * ab[0], a[1] + t * ab[1], a[2] + t * ab[2]])
}

#[inline]
fn dist2_to(p: &[f64; 3], q: &[f64; 3]) -> f64 {
    crate::cloud::dist2(p, q)
}

/// A bounding-volume hierarchy over triangles for nearest-triangle queries.
struct Bvh {
    nodes: Vec<BvhNode>,
    order: Vec<u32>,
}

struct BvhNode {
    lo: [f64; 3],
    hi: [f64; 3],
    /// Leaf: `start..start + count` in `order`; inner: children at `start` and `start + 1`.
    start: u32,
    count: u32,
}

const LEAF_SIZE: usize = 4;

impl Bvh {
    fn new(triangles: &[[[f64; 3]; 3]]) -> Self {
        let mut order: Vec<u32> = (0..triangles.len() as u32).collect();
        let centroids: Vec<[f64; 3]> = triangles
            .iter()
            .map(|t| [0, 1, 2].map(|a| (t[0][a] + t[1][a] + t[2][a]) / 3.0))
            .collect();
        let mut nodes = vec![BvhNode {
            lo: [0.0; 3],
            hi: [0.0; 3],
            start: 0,
            count: 0,
        }];
        // Iterative build: (node, range in `order`).
        let mut stack = vec![(0usize, 0usize, order.len())];
        while let Some((node, start, end)) = stack.pop() {
            let (lo, hi) = bounds_of(&order[start..end], triangles);
            nodes[node].lo = lo;
            nodes[node].hi = hi;
            if end - start <= LEAF_SIZE {
                nodes[node].start = start as u32;
                nodes[node].count = (end - start) as u32;
                continue;
            }
            let (clo, chi) = crate::cloud::bounds(
                &order[start..end]
                    .iter()
                    .map(|&i| centroids[i as usize])
                    .collect::<Vec<_>>(),
            )
            .expect("non-empty range");
            let axis = (0..3)
                .max_by(|&a, &b| (chi[a] - clo[a]).total_cmp(&(chi[b] - clo[b])))
                .unwrap();
            let mid = start + (end - start) / 2;
            order[start..end].select_nth_unstable_by(mid - start, |&x, &y| {
                centroids[x as usize][axis].total_cmp(&centroids[y as usize][axis])
            });
            let left = nodes.len();
            nodes.push(BvhNode {
                lo: [0.0; 3],
                hi: [0.0; 3],
                start: 0,
                count: 0,
            });
            nodes.push(BvhNode {
                lo: [0.0; 3],
                hi: [0.0; 3],
                start: 0,
                count: 0,
            });
            nodes[node].start = left as u32;
            nodes[node].count = 0;
            stack.push((left, start, mid));
            stack.push((left + 1, mid, end));
        }
        Self { nodes, order }
    }

    fn nearest_dist2(&self, p: &[f64; 3], triangles: &[[[f64; 3]; 3]]) -> f64 {
        let mut best = f64::INFINITY;
        let mut stack: Vec<(u32, f64)> = Vec::with_capacity(64);
        stack.push((0, node_dist2(p, &self.nodes[0])));
        while let Some((ni, d)) = stack.pop() {
            if d >= best {
                continue;
            }
            let node = &self.nodes[ni as usize];
            if node.count > 0 {
                for &t in &self.order[node.start as usize..(node.start + node.count) as usize] {
                    best = best.min(point_triangle_dist2(p, &triangles[t as usize]));
                }
            } else {
                let (l, r) = (node.start, node.start + 1);
                let (dl, dr) = (
                    node_dist2(p, &self.nodes[l as usize]),
                    node_dist2(p, &self.nodes[r as usize]),
                );
                // Push the farther child first so the nearer one is explored first.
                if dl < dr {
                    stack.push((r, dr));
                    stack.push((l, dl));
                } else {
                    stack.push((l, dl));
                    stack.push((r, dr));
                }
            }
        }
        best
    }
}

fn bounds_of(ids: &[u32], triangles: &[[[f64; 3]; 3]]) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for &i in ids {
        for v in &triangles[i as usize] {
            for a in 0..3 {
                lo[a] = lo[a].min(v[a]);
                hi[a] = hi[a].max(v[a]);
            }
        }
    }
    (lo, hi)
}

fn node_dist2(p: &[f64; 3], node: &BvhNode) -> f64 {
    crate::cloud::box_dist2(p, &node.lo, &node.hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::dist2;
    use rand::{Rng, SeedableRng};

    fn brute_cd(pred: &[[f64; 3]], clean: &[[f64; 3]]) -> f64 {
        let s = UnitSphere::of(clean).unwrap();
        let (g, r) = (s.apply_all(pred), s.apply_all(clean));
        let one = |a: &[[f64; 3]], b: &[[f64; 3]]| {
            a.iter()
                .map(|p| b.iter().map(|q| dist2(p, q)).fold(f64::INFINITY, f64::min))
                .sum::<f64>()
                / a.len() as f64
        };
        one(&g, &r) + one(&r, &g)
    }

    fn brute_p2m(pred: &[[f64; 3]], mesh: &TriangleMesh) -> f64 {
        let s = UnitSphere::of(&mesh.vertices).unwrap();
        let pts = s.apply_all(pred);
        let tris: Vec<[[f64; 3]; 3]> = mesh
            .triangles
            .iter()
            .map(|t| s.apply_all(&mesh.corners(t)).try_into().unwrap())
            .collect();
        let a = pts
            .iter()
            .map(|p| {
                tris.iter()
                    .map(|t| point_triangle_dist2(p, t))
                    .fold(f64::INFINITY, f64::min)
            })
            .sum::<f64>()
            / pts.len() as f64;
        let b = tris
            .iter()
            .map(|t| {
                pts.iter()
                    .map(|p| point_triangle_dist2(p, t))
                    .fold(f64::INFINITY, f64::min)
            })
            .sum::<f64>()
            / tris.len() as f64;
        a + b
    }

    fn random_mesh(rng: &mut impl Rng, nv: usize, nt: usize) -> TriangleMesh {
        let vertices = (0..nv)
            .map(|_| [rng.random::<f64>(), rng.random(), rng.random()])
            .collect();
        let triangles = (0..nt)
            .map(|_| {
                loop {
                    let t = [
                        rng.random_range(0..nv as u32),
                        rng.random_range(0..nv as u32),
                        rng.random_range(0..nv as u32),
                    ];
                    if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
                        break t;
                    }
                }
            })
            .collect();
        TriangleMesh {
            vertices,
            triangles,
        }
    }

    #[test]
    fn chamfer_matches_brute_force_and_hand_values() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..5 {
            let a: Vec<[f64; 3]> = (0..300)
                .map(|_| [rng.random(), rng.random(), rng.random()])
                .collect();
            let b: Vec<[f64; 3]> = (0..250)
                .map(|_| [rng.random::<f64>() * 3.0, rng.random(), rng.random()])
                .collect();
            let got = chamfer_distance(&a, &b).unwrap();
            assert!((got - brute_cd(&a, &b)).abs() < 1e-12 * got.max(1.0));
        }
        // Clean {(-1,0,0), (1,0,0)}: centre 0, radius 1. Prediction {(-1,0,0), (1,0.5,0)}:
        // pred→clean (0 + 0.25)/2, clean→pred (0 + 0.25)/2, sum 0.25.
        let clean = [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
        let pred = [[-1.0, 0.0, 0.0], [1.0, 0.5, 0.0]];
        assert!((chamfer_distance(&pred, &clean).unwrap() - 0.25).abs() < 1e-15);
        // Scaling both clouds leaves the metric unchanged (it is normalised by the clean cloud).
        let scaled = |c: &[[f64; 3]]| {
            c.iter()
                .map(|p| p.map(|v| 10.0 * v + 3.0))
                .collect::<Vec<_>>()
        };
        assert!((chamfer_distance(&scaled(&pred), &scaled(&clean)).unwrap() - 0.25).abs() < 1e-12);
        assert!(chamfer_distance(&[], &clean).is_none());
    }

    #[test]
    fn point_triangle_distance_by_hand() {
        let t = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        assert_eq!(point_triangle_dist2(&[0.25, 0.25, 2.0], &t), 4.0); // face region
        assert_eq!(point_triangle_dist2(&[-1.0, -1.0, 0.0], &t), 2.0); // vertex a
        assert_eq!(point_triangle_dist2(&[0.5, -2.0, 1.0], &t), 5.0); // edge ab
        assert!((point_triangle_dist2(&[1.0, 1.0, 0.0], &t) - 0.5).abs() < 1e-15); // edge bc
        let degenerate = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        assert_eq!(point_triangle_dist2(&[1.5, 3.0, 4.0], &degenerate), 25.0);
    }

    #[test]
    fn point_triangle_distance_matches_dense_sampling() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let t = [0, 1, 2].map(|_| [rng.random::<f64>(), rng.random(), rng.random()]);
            let p = [
                rng.random::<f64>() * 2.0 - 0.5,
                rng.random::<f64>() * 2.0 - 0.5,
                rng.random::<f64>() * 2.0 - 0.5,
            ];
            let exact = point_triangle_dist2(&p, &t);
            let mut sampled = f64::INFINITY;
            let steps = 200;
            for i in 0..=steps {
                for j in 0..=(steps - i) {
                    let (u, v) = (i as f64 / steps as f64, j as f64 / steps as f64);
                    let q = [0, 1, 2]
                        .map(|a| t[0][a] + u * (t[1][a] - t[0][a]) + v * (t[2][a] - t[0][a]));
                    sampled = sampled.min(dist2(&p, &q));
                }
            }
            assert!(
                exact <= sampled + 1e-12 && sampled - exact < 1e-2 * sampled.max(1e-3),
                "{exact} vs {sampled}"
            );
        }
    }

    #[test]
    fn p2m_matches_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(21);
        for (nv, nt, np) in [(30, 40, 200), (200, 500, 700), (10, 3, 1000)] {
            let mesh = random_mesh(&mut rng, nv, nt);
            let pts: Vec<[f64; 3]> = (0..np)
                .map(|_| [rng.random::<f64>() * 1.2, rng.random(), rng.random()])
                .collect();
            let got = point_to_mesh(&pts, &mesh).unwrap();
            let want = brute_p2m(&pts, &mesh);
            assert!(
                (got - want).abs() < 1e-12 * want.max(1.0),
                "{got} vs {want}"
            );
        }
    }

    #[test]
    fn p2m_by_hand() {
        // Unit square in z = 0 as two triangles, normalised: centre (0.5, 0.5, 0), radius √0.5.
        let mesh = TriangleMesh {
            vertices: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [0.0, 1.0, 0.0],
            ],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
        };
        // One point 0.1 above the centre: point term (0.1/r)² = 0.02; both faces
        // touch the point's projection, so face term 0.02 too.
        let got = point_to_mesh(&[[0.5, 0.5, 0.1]], &mesh).unwrap();
        assert!((got - 0.04).abs() < 1e-14, "{got}");
    }
}
