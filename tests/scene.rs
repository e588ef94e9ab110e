//! LAS/LAZ scenes streamed from disk (`filter --stream always`) give the
//! same file, byte for byte, as the same cloud filtered in memory, tiled or
//! in one piece, with the embedded model.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use hybridpf_pointcloud::ply::ReadLimits;
use hybridpf_pointcloud::{CloudFile, Format};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_hybridpf"))
}

fn run(args: &[&str]) -> Output {
    let out = bin().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "hybridpf {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A LAS 1.4 point-format-6 file at georeferenced coordinates (1 mm scale):
/// the noisy cloud scaled to 100 m, every field set, classes 2 and 5
/// alternating in bands.
fn write_las(positions: &[[f64; 3]], out: &Path) {
    const HEADER: usize = 375;
    let n = positions.len();
    let scale = [0.001; 3];
    let offset = [500_000.0, 4_000_000.0, 100.0];
    let mut h = vec![0u8; HEADER];
    h[..4].copy_from_slice(b"LASF");
    h[4..6].copy_from_slice(&7u16.to_le_bytes());
    h[24] = 1;
    h[25] = 4;
    h[26..34].copy_from_slice(b"scanner\0");
    h[58..66].copy_from_slice(b"testgen\0");
    h[94..96].copy_from_slice(&(HEADER as u16).to_le_bytes());
    h[96..100].copy_from_slice(&(HEADER as u32).to_le_bytes());
    h[104] = 6;
    h[105..107].copy_from_slice(&30u16.to_le_bytes());
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let mut records = Vec::with_capacity(n * 30);
    for (i, p) in positions.iter().enumerate() {
        for a in 0..3 {
            let q = (p[a] * 100.0 / scale[a]).round() as i32;
            let v = q as f64 * scale[a] + offset[a];
            lo[a] = lo[a].min(v);
            hi[a] = hi[a].max(v);
            records.extend_from_slice(&q.to_le_bytes());
        }
        records.extend_from_slice(&((i * 37) as u16).to_le_bytes()); // intensity
        records.push(0x11); // return 1 of 1
        records.push(0);
        records.push(if (i / 500) % 2 == 0 { 2 } else { 5 }); // class
        records.push((i % 251) as u8); // user data
        records.extend_from_slice(&((i % 3000) as i16 - 1500).to_le_bytes());
        records.extend_from_slice(&((i % 7) as u16).to_le_bytes());
        records.extend_from_slice(&(1.0e8 + i as f64 * 1e-3).to_le_bytes());
    }
    for a in 0..3 {
        h[131 + 8 * a..139 + 8 * a].copy_from_slice(&scale[a].to_le_bytes());
        h[155 + 8 * a..163 + 8 * a].copy_from_slice(&offset[a].to_le_bytes());
        h[179 + 16 * a..187 + 16 * a].copy_from_slice(&hi[a].to_le_bytes());
        h[187 + 16 * a..195 + 16 * a].copy_from_slice(&lo[a].to_le_bytes());
    }
    h[247..255].copy_from_slice(&(n as u64).to_le_bytes());
    h[255..263].copy_from_slice(&(n as u64).to_le_bytes());
    h.extend_from_slice(&records);
    std::fs::write(out, h).unwrap();
}

fn noisy_las(dir: &Path, points: usize) -> PathBuf {
    let mesh = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/train-meshes/pinion.off");
    let clean = dir.join("clean.ply");
    let noisy = dir.join("noisy.ply");
    run(&[
        "sample",
        "--points",
        &points.to_string(),
        path(&mesh),
        path(&clean),
    ]);
    run(&["noise", "--level", "0.01", path(&clean), path(&noisy)]);
    let cloud = CloudFile::read(
        &std::fs::read(&noisy).unwrap(),
        &ReadLimits::default(),
        None,
    )
    .unwrap();
    let las = dir.join("noisy.las");
    write_las(cloud.positions(), &las);
    las
}

fn filtered(input: &Path, output: &Path, args: &[&str]) -> (Vec<u8>, String) {
    let mut all = vec!["filter", path(input), path(output)];
    all.extend_from_slice(args);
    let out = run(&all);
    (
        std::fs::read(output).unwrap(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn streamed_scenes_equal_the_in_memory_path() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let las = noisy_las(d, 12_000);
    let laz = d.join("noisy.laz");
    run(&["filter", path(&las), path(&laz), "--iterations", "0"]);

    let cases: [(&Path, &str, &[&str]); 4] = [
        (&las, "las", &["--tile-points", "4000"]),
        (&laz, "laz", &["--tile-points", "4000"]),
        (&las, "laz", &["--tile-points", "4000"]), // LAS in, LAZ out
        (&las, "las", &["--tile-points", "4000", "--classes", "2"]),
    ];
    for (i, (input, ext, args)) in cases.iter().enumerate() {
        let memory = d.join(format!("memory{i}.{ext}"));
        let streamed = d.join(format!("streamed{i}.{ext}"));
        let (a, _) = filtered(input, &memory, &[args, &["--stream", "never"][..]].concat());
        let (b, log) = filtered(
            input,
            &streamed,
            &[args, &["--stream", "always", "--scratch-dir", path(d)][..]].concat(),
        );
        assert!(log.contains("streaming 12000 points"), "{log}");
        assert!(log.contains(" tiles, "), "case {i} is tiled: {log}");
        assert!(
            a == b,
            "case {i} ({ext} {args:?}): the streamed file differs"
        );
        // The filter moved points, and only the selected ones.
        let (src, out) = (
            CloudFile::read(&std::fs::read(input).unwrap(), &ReadLimits::default(), None).unwrap(),
            CloudFile::read(&b, &ReadLimits::default(), None).unwrap(),
        );
        assert_eq!(out.format(), Format::parse(ext).unwrap());
        let only_class_2 = args.contains(&"--classes");
        let mut moved = 0;
        for (j, (p, q)) in src.positions().iter().zip(out.positions()).enumerate() {
            if p != q {
                moved += 1;
                assert!(
                    !only_class_2 || (j / 500) % 2 == 0,
                    "case {i}: point {j} is not class 2"
                );
            }
        }
        let selected = if only_class_2 { 6_000 } else { 12_000 };
        assert!(
            moved > selected * 3 / 4,
            "case {i}: {moved} of {selected} points moved"
        );
    }

    // One tile: the untiled path, whichever way it is read.
    let (a, _) = filtered(
        &las,
        &d.join("whole.las"),
        &["--tile-points", "0", "--stream", "never"],
    );
    let (b, _) = filtered(&las, &d.join("whole-streamed.las"), &["--stream", "always"]);
    assert!(
        a == b,
        "one tile: the streamed file differs from the untiled path"
    );

    // Scratch files are gone.
    let left: Vec<_> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("hybridpf-scene-"))
        .collect();
    assert!(left.is_empty(), "scratch left behind: {left:?}");
}

#[test]
fn streaming_refuses_what_it_cannot_do() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let las = noisy_las(d, 3_000);
    let ply = d.join("noisy.ply");
    for (input, extra, why) in [
        (&las, &["--outliers", "remove"][..], "--outliers keep"),
        (&las, &["--emit", "displacement"][..], "--emit"),
        (&las, &["--tile-points", "0"][..], "--tile-points 0"),
        (&ply, &[][..], "only LAS and LAZ"),
    ] {
        let out_path = d.join("out.las");
        let out = bin()
            .args(["filter", path(input), path(&out_path), "--stream", "always"])
            .args(extra)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(why),
            "{extra:?}: {err}"
        );
    }
}
