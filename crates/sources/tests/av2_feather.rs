//! Bad Argoverse 2 feather files: a missing column, a wrong column type, nulls, a corrupt
//! or truncated file, each a clear error naming the file and the column (never a panic).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow_array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use arrow_ipc::writer::{FileWriter, IpcWriteOptions};
use sources::av2::feather::Table;
use sources::av2::{Annotations, EgoPoses};

fn real(name: &str) -> PathBuf {
    testkit::testdata(&format!("av2-log/{name}"))
}

/// Writes `columns` as a feather file (LZ4-frame compressed, as Argoverse 2's).
fn write(path: &Path, columns: Vec<(&str, ArrayRef)>) {
    let batch = RecordBatch::try_from_iter(columns).expect("batch");
    let options = IpcWriteOptions::default()
        .try_with_compression(Some(arrow_ipc::CompressionType::LZ4_FRAME))
        .expect("lz4");
    let file = std::fs::File::create(path).expect("create");
    let mut w = FileWriter::try_new_with_options(file, &batch.schema(), options).expect("writer");
    w.write(&batch).expect("write");
    w.finish().expect("finish");
}

fn f64s(v: &[f64]) -> ArrayRef {
    Arc::new(Float64Array::from(v.to_vec()))
}

fn pose_columns(ts: ArrayRef, qw: ArrayRef) -> Vec<(&'static str, ArrayRef)> {
    vec![
        ("timestamp_ns", ts),
        ("qw", qw),
        ("qx", f64s(&[0.0, 0.0])),
        ("qy", f64s(&[0.0, 0.0])),
        ("qz", f64s(&[0.0, 0.0])),
        ("tx_m", f64s(&[1.0, 2.0])),
        ("ty_m", f64s(&[0.0, 0.0])),
        ("tz_m", f64s(&[0.0, 0.0])),
    ]
}

#[test]
fn a_written_feather_reads_back() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let path = tmp.path().join("city_SE3_egovehicle.feather");
    let ts: ArrayRef = Arc::new(Int64Array::from(vec![20, 10]));
    write(&path, pose_columns(ts, f64s(&[1.0, 2.0])));
    let poses = EgoPoses::read(&path).expect("poses");
    assert_eq!(poses.timestamps, vec![10, 20]);
    // Sorted by time; the quaternion (2, 0, 0, 0) is normalised.
    assert_eq!(poses.at(10).map(|p| p.translation.vector.x), Some(2.0));
    assert!((poses.at(10).expect("pose").rotation.w - 1.0).abs() < 1e-12);
    assert!(poses.at(15).is_none());
}

#[test]
fn bad_columns_name_the_file_the_column_and_the_row() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let path = tmp.path().join("city_SE3_egovehicle.feather");
    let ts = || -> ArrayRef { Arc::new(Int64Array::from(vec![10, 20])) };
    let cases: Vec<(Vec<(&str, ArrayRef)>, &str)> = vec![
        // qw as text.
        (
            pose_columns(ts(), Arc::new(StringArray::from(vec!["1", "1"]))),
            "column `qw`: expected floating-point numbers, found Utf8",
        ),
        // Timestamps as floats.
        (
            pose_columns(f64s(&[1.0, 2.0]), f64s(&[1.0, 1.0])),
            "column `timestamp_ns`: expected integers",
        ),
        // A null.
        (
            pose_columns(ts(), Arc::new(Float64Array::from(vec![Some(1.0), None]))),
            "column `qw`, row 1: expected a value, found null",
        ),
        // A zero quaternion.
        (
            pose_columns(ts(), f64s(&[1.0, 0.0])),
            "row 1: expected a rotation quaternion",
        ),
        // A repeated timestamp.
        (
            pose_columns(Arc::new(Int64Array::from(vec![10, 10])), f64s(&[1.0, 1.0])),
            "found 10 twice",
        ),
        // A missing column.
        (
            pose_columns(ts(), f64s(&[1.0, 1.0]))[..7].to_vec(),
            "column `tz_m`: missing",
        ),
        // Not finite.
        (
            pose_columns(ts(), f64s(&[1.0, f64::NAN])),
            "expected a finite number, found NaN",
        ),
    ];
    for (columns, expect) in cases {
        write(&path, columns);
        let e = EgoPoses::read(&path).expect_err("bad poses").to_string();
        assert!(e.contains("city_SE3_egovehicle.feather"), "{e}");
        assert!(e.contains(expect), "{expect:?} not in {e}");
    }
}

#[test]
fn corrupt_and_truncated_files_are_errors_not_panics() {
    let bytes = std::fs::read(real("annotations.feather")).expect("read");
    let path = Path::new("annotations.feather");
    assert_eq!(
        Table::from_bytes(path, bytes.clone())
            .expect("intact")
            .rows(),
        11_364
    );
    // Truncated anywhere, and with bytes overwritten: always an error naming the file
    // (or, for a change the format cannot detect, a table), never a panic.
    let n = bytes.len();
    for cut in (0..n).step_by(n / 97 + 1).chain([n - 1, n - 8, 6, 8]) {
        let e = Table::from_bytes(path, bytes[..cut].to_vec()).expect_err("truncated");
        assert!(e.to_string().starts_with("annotations.feather"), "{e}");
    }
    let mut errors = 0;
    for k in 0..200 {
        let mut b = bytes.clone();
        let at = (k * 7919 + 13) % n;
        b[at] ^= 0x5a;
        if let Ok(t) = Table::from_bytes(path, b) {
            // Whatever survives reads as columns with a value or an error per row.
            let _ = t.f64_column("length_m");
            let _ = t.string_column("category");
        } else {
            errors += 1;
        }
    }
    println!("{errors} of 200 corrupted files rejected");
    // Not an Arrow file at all.
    let e = Table::from_bytes(path, b"timestamp_ns,qw\n1,2\n".to_vec()).expect_err("csv");
    assert!(e.to_string().contains("not a readable feather"), "{e}");
    // The whole reader on a corrupt annotations file.
    let tmp = tempfile::tempdir().expect("tempdir");
    let bad = tmp.path().join("annotations.feather");
    std::fs::write(&bad, &bytes[..n / 2]).expect("write");
    let e = Annotations::read(&bad).expect_err("corrupt").to_string();
    assert!(
        e.contains("annotations.feather") && e.contains("not a readable feather"),
        "{e}"
    );
}

/// Regression (fuzz target av2_feather): a footer block with a negative body length made
/// arrow-ipc's reader unwrap `None` (a panic); one claiming a huge body made it allocate
/// that much. Both are now errors naming the block.
#[test]
fn footer_blocks_outside_the_file_are_errors_not_panics() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let path = tmp.path().join("city_SE3_egovehicle.feather");
    let ts: ArrayRef = Arc::new(Int64Array::from(vec![10, 20]));
    write(&path, pose_columns(ts, f64s(&[1.0, 1.0])));
    let bytes = std::fs::read(&path).expect("read");
    // The footer's first record-batch block: offset (i64), metadata length (i32, padded),
    // body length (i64), stored inline; find it and change the body length.
    let n = bytes.len();
    let footer_len = i32::from_le_bytes(bytes[n - 10..n - 6].try_into().expect("4 bytes"));
    let start = n - 10 - usize::try_from(footer_len).expect("positive");
    let footer = arrow_ipc::root_as_footer(&bytes[start..n - 10]).expect("footer");
    let block = footer.recordBatches().expect("batches").get(0);
    let mut pattern = block.offset().to_le_bytes().to_vec();
    pattern.extend(block.metaDataLength().to_le_bytes());
    pattern.extend([0; 4]);
    pattern.extend(block.bodyLength().to_le_bytes());
    let at = start
        + bytes[start..]
            .windows(pattern.len())
            .position(|w| w == pattern.as_slice())
            .expect("the block in the footer");
    for body in [-1i64, 1 << 40] {
        let mut bad = bytes.clone();
        bad[at + 16..at + 24].copy_from_slice(&body.to_le_bytes());
        let e = Table::from_bytes(&path, bad)
            .expect_err("bad block")
            .to_string();
        assert!(
            e.contains("not a readable feather")
                && e.contains(&format!("record batch block 0 (offset {}", block.offset()))
                && e.contains(&format!(
                    "{body} body bytes) does not lie inside the {n}-byte file"
                )),
            "{e}"
        );
    }
}
