//! The exported file also loads and runs in `tract` (Sonos' pure-Rust ONNX runtime): its
//! command line runs the graph on the inputs of a `.npz` bundle and checks the outputs
//! against the burn model's, stored in the same bundle (tract's own comparison, at
//! 1e-4; outputs moved by 1e-3 must fail it). Runs when `BEVGRAPH_TRACT` names the
//! `tract` binary or `scripts/install-tract.sh` has put one in `.cache/tract/bin`; says
//! SKIPPED otherwise (and fails when `BEVGRAPH_REQUIRE_TRACT=1`).

mod common;

use std::path::PathBuf;
use std::process::Command;

use burn::prelude::*;
use common::{host, input, network, outputs};
use model::StsuConfig;
use model::backbone::{BackboneConfig, MobileNetV2Config};

/// The `tract` binary, or `None` with a SKIPPED line.
fn tract(test: &str) -> Option<PathBuf> {
    let installed = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../.cache/tract/bin/tract"
    ));
    let found = std::env::var_os("BEVGRAPH_TRACT")
        .map(PathBuf::from)
        .or_else(|| installed.is_file().then_some(installed));
    if found.is_none() {
        let why = "no tract binary (scripts/install-tract.sh, or set BEVGRAPH_TRACT)";
        if std::env::var("BEVGRAPH_REQUIRE_TRACT").is_ok_and(|v| v == "1") {
            panic!("{test}: BEVGRAPH_REQUIRE_TRACT=1 but {why}");
        }
        eprintln!("SKIPPED {test}: {why}");
    }
    found
}

/// One array of a bundle: name, numpy dtype, shape, little-endian bytes.
#[derive(Clone)]
struct Array {
    name: String,
    dtype: &'static str,
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

impl Array {
    fn f32(name: &str, (shape, data): (Vec<usize>, Vec<f32>)) -> Self {
        Array {
            name: name.to_owned(),
            dtype: "<f4",
            shape,
            bytes: data.iter().flat_map(|x| x.to_le_bytes()).collect(),
        }
    }

    /// The `.npy` file (format 1.0).
    fn npy(&self) -> Vec<u8> {
        let dims: Vec<String> = self.shape.iter().map(usize::to_string).collect();
        let shape = match dims.len() {
            1 => format!("({},)", dims[0]),
            _ => format!("({})", dims.join(", ")),
        };
        let mut header = format!(
            "{{'descr': '{}', 'fortran_order': False, 'shape': {shape}, }}",
            self.dtype
        );
        // Magic (6) + version (2) + length (2) + header + '\n', padded to 64 bytes.
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend((header.len() as u16).to_le_bytes());
        out.extend(header.as_bytes());
        out.extend(&self.bytes);
        out
    }
}

/// CRC-32 (IEEE), as zip needs it.
fn crc32(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// A `.npz`: an uncompressed zip of `NAME.npy` files.
fn npz(arrays: &[Array]) -> Vec<u8> {
    let (mut out, mut central) = (Vec::new(), Vec::new());
    for a in arrays {
        let (name, data) = (format!("{}.npy", a.name), a.npy());
        let (crc, size, offset) = (crc32(&data), data.len() as u32, out.len() as u32);
        // version 2.0, no flags, stored, no time, CRC, sizes, name length, no extra
        let fields = |sig: u32, central: bool| {
            let mut h = sig.to_le_bytes().to_vec();
            if central {
                h.extend(20u16.to_le_bytes()); // made by
            }
            h.extend(20u16.to_le_bytes());
            h.extend([0u8; 8]); // flags, method, time, date
            h.extend(crc.to_le_bytes());
            h.extend(size.to_le_bytes());
            h.extend(size.to_le_bytes());
            h.extend((name.len() as u16).to_le_bytes());
            h.extend(0u16.to_le_bytes()); // extra
            if central {
                h.extend([0u8; 6]); // comment length, disk, internal attributes
                h.extend(0u32.to_le_bytes()); // external attributes
                h.extend(offset.to_le_bytes());
            }
            h.extend(name.as_bytes());
            h
        };
        out.extend(fields(0x0403_4b50, false));
        out.extend(&data);
        central.extend(fields(0x0201_4b50, true));
    }
    let (start, len) = (out.len() as u32, central.len() as u32);
    out.extend(central);
    out.extend(0x0605_4b50u32.to_le_bytes());
    out.extend([0u8; 4]); // disk numbers
    out.extend((arrays.len() as u16).to_le_bytes());
    out.extend((arrays.len() as u16).to_le_bytes());
    out.extend(len.to_le_bytes());
    out.extend(start.to_le_bytes());
    out.extend(0u16.to_le_bytes());
    out
}

#[test]
fn npz_writer_matches_the_zip_crc_and_npy_layout() {
    // The CRC-32 check value of "123456789".
    assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    let a = Array::f32("x", (vec![2], vec![1.0, 2.0]));
    let npy = a.npy();
    assert_eq!(&npy[..8], b"\x93NUMPY\x01\x00");
    let header_len = u16::from_le_bytes([npy[8], npy[9]]) as usize;
    assert_eq!((10 + header_len) % 64, 0);
    assert!(std::str::from_utf8(&npy[10..10 + header_len]).is_ok_and(|h| h.contains("(2,)")));
    assert_eq!(npy.len(), 10 + header_len + 8);
    let npy_len = npy.len();
    let z = npz(&[a]);
    assert_eq!(&z[..4], b"PK\x03\x04");
    let eocd = &z[z.len() - 22..];
    assert_eq!(&eocd[..4], b"PK\x05\x06");
    // The central directory: one 46-byte record + "x.npy", right after the local entry.
    let dir_len = u32::from_le_bytes([eocd[12], eocd[13], eocd[14], eocd[15]]) as usize;
    let dir_at = u32::from_le_bytes([eocd[16], eocd[17], eocd[18], eocd[19]]) as usize;
    assert_eq!(dir_len, 46 + 5);
    assert_eq!(dir_at, 30 + 5 + npy_len);
    assert_eq!(&z[dir_at..dir_at + 4], b"PK\x01\x02");
    assert_eq!(dir_at + dir_len + 22, z.len());
}

#[test]
fn tract_runs_the_exported_graph() {
    let Some(tract) = tract("tract_runs_the_exported_graph") else {
        return;
    };
    // The tiny preset (ResNet, DETR's zero decoder target) and the demo model's layout
    // (MobileNetV2 with ReLU6, the ASPP's pooled branch, the query embeddings as target).
    let mut mnv2 = StsuConfig::tiny();
    mnv2.backbone = BackboneConfig::MobileNetV2(MobileNetV2Config::new().with_width_mult(0.25));
    mnv2.transformer.query_as_target = true;
    mnv2.input_size = [64, 112];
    for (i, cfg) in [StsuConfig::tiny(), mnv2].iter().enumerate() {
        check_in_tract(&tract, cfg, 81 + 10 * i as u64);
    }
}

/// Runs `cfg`'s exported network in tract on a batch of 2 and compares with burn.
fn check_in_tract(tract: &std::path::Path, cfg: &StsuConfig, seed: u64) {
    let dev = Device::flex();
    let net = network(cfg, &dev, seed);
    let exported = onnx::export(&net, cfg, &onnx::ExportOptions::default()).expect("exports");
    let tmp = tempfile::tempdir().expect("tempdir");
    let model_path = tmp.path().join("tiny.onnx");
    onnx::write_model(&model_path, &exported).expect("writes");

    let batch = input(cfg.input_size, &[true, false], &dev, seed + 1);
    let inputs = [
        Array::f32(onnx::INPUTS[0], host(batch.images.clone())),
        Array::f32(onnx::INPUTS[1], host(batch.intrinsics.clone())),
        Array::f32(onnx::INPUTS[2], host(batch.camera_height.clone())),
        Array {
            name: onnx::INPUTS[3].to_owned(),
            dtype: "|b1",
            shape: vec![2],
            bytes: vec![1, 0],
        },
    ];
    let o = net.forward(batch);
    let reference = outputs(o);
    let run = |outputs: &[(Vec<usize>, Vec<f32>)], file: &str| {
        let mut all: Vec<Array> = inputs.iter().map(Array::clone).collect();
        for (name, r) in onnx::OUTPUTS.iter().zip(outputs) {
            all.push(Array::f32(name, r.clone()));
        }
        let bundle = tmp.path().join(file);
        std::fs::write(&bundle, npz(&all)).expect("writes the bundle");
        let out = Command::new(tract)
            .arg(&model_path)
            .arg("run")
            .arg("--input-from-npz")
            .arg(&bundle)
            .arg("--assert-output-bundle")
            .arg(&bundle)
            // absolute 1e-4, relative 1e-4, no outliers
            .arg("--approx-custom")
            .arg("1e-4,1e-4,0")
            .output()
            .expect("runs tract");
        let log = format!(
            "{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        (out.status.success(), log)
    };
    let (ok, log) = run(&reference, "io.npz");
    assert!(
        ok,
        "tract's outputs differ from burn's (or tract failed):\n{log}"
    );
    // The comparison is live: outputs moved by 1e-3 fail it.
    let moved: Vec<_> = reference
        .iter()
        .map(|(s, d)| (s.clone(), d.iter().map(|x| x + 1e-3).collect()))
        .collect();
    let (ok, log) = run(&moved, "moved.npz");
    assert!(!ok, "tract accepted outputs moved by 1e-3:\n{log}");
    assert!(log.contains("Mismatch"), "{log}");
}
