//! Agreement with the character dataset: RNE on the bundled `two-link` arm reproduces the
//! torque and its components (`tau`, `m = H qdd`, `c`, `g`, `H`) of every sample of
//! `data/character_data.npz` to 1e-9.
//!
//! The npz is an uncompressed zip of `.npy` members; a minimal reader of stored zip entries
//! and little-endian f64 C-order arrays lives below so the test needs no extra crates.
mod common;
use std::collections::HashMap;

use delan_sim::{coriolis, crba, gravity, rnea, Data};

fn u16le(b: &[u8], at: usize) -> usize {
    u16::from_le_bytes([b[at], b[at + 1]]) as usize
}

fn u32le(b: &[u8], at: usize) -> usize {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]]) as usize
}

/// Members of a zip archive whose entries are all stored (method 0), by name.
fn read_stored_zip(bytes: &[u8]) -> HashMap<String, &[u8]> {
    // The end-of-central-directory record is the last 22 bytes when there is no comment.
    let eocd = (0..=bytes.len() - 22)
        .rev()
        .find(|&i| u32le(bytes, i) == 0x0605_4b50)
        .expect("end of central directory");
    let count = u16le(bytes, eocd + 10);
    let mut at = u32le(bytes, eocd + 16);
    let mut out = HashMap::new();
    for _ in 0..count {
        assert_eq!(u32le(bytes, at), 0x0201_4b50, "central directory entry");
        let method = u16le(bytes, at + 10);
        let size = u32le(bytes, at + 20);
        let name_len = u16le(bytes, at + 28);
        let extra_len = u16le(bytes, at + 30);
        let comment_len = u16le(bytes, at + 32);
        let local = u32le(bytes, at + 42);
        let name = String::from_utf8(bytes[at + 46..at + 46 + name_len].to_vec()).unwrap();
        assert_eq!(
            method, 0,
            "member {name} is compressed; this reader only reads stored"
        );
        assert_eq!(u32le(bytes, local), 0x0403_4b50, "local header");
        let data = local + 30 + u16le(bytes, local + 26) + u16le(bytes, local + 28);
        out.insert(name, &bytes[data..data + size]);
        at += 46 + name_len + extra_len + comment_len;
    }
    out
}

/// A `.npy` array of `<f8` in C order: (shape, values).
fn read_npy(b: &[u8]) -> (Vec<usize>, Vec<f64>) {
    assert_eq!(&b[..6], b"\x93NUMPY");
    let (hlen, start) = match b[6] {
        1 => (u16le(b, 8), 10),
        _ => (u32le(b, 8), 12),
    };
    let header = std::str::from_utf8(&b[start..start + hlen]).unwrap();
    assert!(header.contains("'descr': '<f8'"), "dtype: {header}");
    assert!(header.contains("'fortran_order': False"), "order: {header}");
    let shape_text = &header[header.find("'shape': (").unwrap() + 10..];
    let shape_text = &shape_text[..shape_text.find(')').unwrap()];
    let shape: Vec<usize> = shape_text
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().unwrap())
        .collect();
    let body = &b[start + hlen..];
    let n: usize = shape.iter().product();
    assert_eq!(body.len(), 8 * n);
    let values = body
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    (shape, values)
}

#[test]
fn two_link_reproduces_every_sample() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../data/character_data.npz");
    let bytes = std::fs::read(path).expect("data/character_data.npz");
    let members = read_stored_zip(&bytes);
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../data/character_data.json"
        ))
        .unwrap(),
    )
    .unwrap();
    let labels: Vec<&str> = meta["labels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l.as_str().unwrap())
        .collect();
    assert_eq!(labels.len(), 20);

    let model = common::bundled("two-link").unwrap();
    let mut data = Data::new(&model);
    let zero = [0.0; 2];
    let mut samples = 0;
    let mut worst = 0.0f64;
    let mut check = |what: &str, label: &str, k: usize, got: f64, want: f64| {
        let err = (got - want).abs();
        assert!(
            err <= 1e-9 * want.abs().max(1.0),
            "{label}[{k}] {what}: got {got:e}, dataset {want:e}"
        );
        worst = worst.max(err);
    };
    for label in &labels {
        let field = |f: &str| {
            let (shape, v) = read_npy(members[&format!("{label}/{f}.npy")]);
            (shape, v)
        };
        let (shape, q) = field("q");
        let n = shape[0];
        assert_eq!(shape, vec![n, 2]);
        let (_, qd) = field("qd");
        let (_, qdd) = field("qdd");
        let (_, tau) = field("tau");
        let (_, m) = field("m");
        let (_, c) = field("c");
        let (_, g) = field("g");
        let (hshape, h) = field("H");
        assert_eq!(hshape, vec![n, 2, 2]);
        for k in 0..n {
            let (q, qd, qdd) = (
                &q[2 * k..2 * k + 2],
                &qd[2 * k..2 * k + 2],
                &qdd[2 * k..2 * k + 2],
            );
            let t = rnea(&model, &mut data, q, qd, qdd).clone();
            let inertial =
                rnea(&model, &mut data, q, &zero, qdd).clone() - gravity(&model, &mut data, q);
            let cor = coriolis(&model, &mut data, q, qd).clone();
            let gr = gravity(&model, &mut data, q).clone();
            let hm = crba(&model, &mut data, q).clone();
            for i in 0..2 {
                check("tau", label, k, t[i], tau[2 * k + i]);
                check("m", label, k, inertial[i], m[2 * k + i]);
                check("c", label, k, cor[i], c[2 * k + i]);
                check("g", label, k, gr[i], g[2 * k + i]);
                for j in 0..2 {
                    check("H", label, k, hm[(i, j)], h[4 * k + 2 * i + j]);
                }
            }
            samples += 1;
        }
    }
    assert_eq!(samples, meta["total_samples"].as_u64().unwrap() as usize);
    eprintln!("{samples} samples, worst absolute deviation {worst:e}");
}
