//! Replays the committed LAS/LAZ and PCD fuzz corpora (fuzz/corpus/{las,pcd}_reader)
//! through the properties the fuzz targets check.

use hybridpf_pointcloud::format_fuzzing::{check_las, check_pcd};

fn replay(name: &str, check: fn(&[u8])) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/corpus")
        .join(name);
    let mut n = 0;
    for entry in std::fs::read_dir(dir).expect("fuzz corpus is committed") {
        check(&std::fs::read(entry.unwrap().path()).unwrap());
        n += 1;
    }
    assert!(n >= 6, "{name}: {n} inputs");
}

#[test]
fn las_corpus_replays_cleanly() {
    replay("las_reader", check_las);
}

#[test]
fn pcd_corpus_replays_cleanly() {
    replay("pcd_reader", check_pcd);
}

/// Every LAS/LAZ corpus input read block by block from disk
/// (`LasFileReader`) reads as the in-memory reader reads it (the same
/// records, or an error where it gives one), and written back block by block
/// (`LasFileWriter`) gives the bytes `write_las` gives.
#[test]
fn las_corpus_streams_as_it_reads() {
    use hybridpf_pointcloud::las::{LasFileReader, LasFileWriter, read_las, write_las};
    use hybridpf_pointcloud::ply::ReadLimits;

    let relaxed = ReadLimits {
        max_bytes: usize::MAX,
        max_header_bytes: 4096,
        max_points: usize::MAX,
    };
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/corpus/las_reader");
    let scratch = tempfile::tempdir().unwrap();
    let (input, output) = (
        scratch.path().join("in.las"),
        scratch.path().join("out.las"),
    );
    let (mut read, mut refused) = (0, 0);
    for entry in std::fs::read_dir(dir).expect("fuzz corpus is committed") {
        let path = entry.unwrap().path();
        let data = std::fs::read(&path).unwrap();
        std::fs::write(&input, &data).unwrap();
        let memory = read_las(&data, &relaxed);
        // Small blocks, so that block edges fall inside LAZ chunks.
        let streamed = LasFileReader::open(&input).and_then(|mut r| {
            let mut all = Vec::new();
            let mut block = Vec::new();
            while r.read_records(7, &mut block)? > 0 {
                all.extend_from_slice(&block);
            }
            Ok((r, all))
        });
        let (cloud, (mut reader, records)) = match (memory, streamed) {
            (Ok(c), Ok(s)) => (c, s),
            (Err(_), Err(_)) => {
                refused += 1;
                continue;
            }
            (m, s) => panic!(
                "{}: in memory {:?}, streamed {:?}",
                path.display(),
                m.err(),
                s.err()
            ),
        };
        read += 1;
        let len = cloud.header.record_length as usize;
        assert_eq!(records.len(), cloud.len() * len, "{}", path.display());
        for i in 0..cloud.len() {
            assert_eq!(
                &records[i * len..(i + 1) * len],
                cloud.record(i),
                "{}",
                path.display()
            );
        }
        let expected = write_las(&cloud).map(|(bytes, _)| bytes);
        reader.rewind().unwrap();
        let written =
            LasFileWriter::create(&output, &reader, cloud.is_compressed()).and_then(|mut w| {
                let mut block = Vec::new();
                let mut at = 0;
                while reader.read_records(5, &mut block)? > 0 {
                    let n = block.len() / len;
                    w.write_block(&mut block, &cloud.positions[at..at + n])?;
                    at += n;
                }
                w.finish()
            });
        match (expected, written) {
            (Ok(bytes), Ok(_)) => assert!(
                std::fs::read(&output).unwrap() == bytes,
                "{}: the streamed file differs",
                path.display()
            ),
            (Err(_), Err(_)) => {}
            (e, w) => panic!(
                "{}: in memory {:?}, streamed {:?}",
                path.display(),
                e.err(),
                w.err()
            ),
        }
    }
    assert!(
        read >= 20 && refused >= 20,
        "{read} read, {refused} refused"
    );
}
