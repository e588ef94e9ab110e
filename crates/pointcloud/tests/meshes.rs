//! Every training mesh in ../shared/data/train-meshes loads and samples.

use std::path::PathBuf;

use hybridpf_pointcloud::TriangleMesh;
use hybridpf_pointcloud::sampling::sample_blue_noise;

fn mesh_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/train-meshes")
}

#[test]
fn all_training_meshes_load_and_sample() {
    let mut names: Vec<_> = std::fs::read_dir(mesh_dir())
        .expect("../shared/data/train-meshes is present")
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "off"))
        .collect();
    names.sort();
    assert_eq!(names.len(), 42);
    for path in names {
        let mesh = TriangleMesh::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(mesh.triangles.len() >= 4, "{}", path.display());
        let area: f64 = mesh.triangle_areas().iter().sum();
        assert!(area > 0.0, "{}", path.display());
        let pts = sample_blue_noise(&mesh, 500, 1);
        assert_eq!(pts.len(), 500, "{}", path.display());
    }
}
