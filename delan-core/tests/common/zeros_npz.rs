//! Archives of float64 zeros of any size, written without holding them: deflate bombs.
use std::io::Write;
use std::path::Path;

/// An npy version 1.0 preamble of a float64 vector of `len` values.
fn preamble(len: u64) -> Vec<u8> {
    let mut header =
        format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({len},), }}").into_bytes();
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(b' ');
    }
    header.push(b'\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(&header);
    out
}

/// Writes an `np.savez_compressed`-like archive whose members (`name`, `len`) are float64
/// zeros, streamed through deflate in 1 MiB pieces (nothing large is held): about 1 MB of
/// archive per GB of data, within the reader's deflate-ratio check.
pub fn zeros_npz(path: &Path, members: &[(&str, u64)]) {
    let file = std::fs::File::create(path).unwrap();
    let mut zip = zip::ZipWriter::new(std::io::BufWriter::new(file));
    let zeros = vec![0u8; 1 << 20];
    for (name, len) in members {
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Deflated);
        zip.start_file(*name, opts).unwrap();
        zip.write_all(&preamble(*len)).unwrap();
        let mut left = len * 8;
        while left > 0 {
            let n = left.min(zeros.len() as u64) as usize;
            zip.write_all(&zeros[..n]).unwrap();
            left -= n as u64;
        }
    }
    zip.finish().unwrap().flush().unwrap();
}
