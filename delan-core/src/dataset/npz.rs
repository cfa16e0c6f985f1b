//! numpy's `.npz` archives, read and written without trusting a byte of the input.
//!
//! An `.npz` is a zip archive of `.npy` members: `np.savez` stores them, `np.savez_compressed`
//! deflates them. Each member starts with the magic `\x93NUMPY`, a version, a header length
//! and a Python-literal header `{'descr': '<f8', 'fortran_order': False, 'shape': (N, n), }`,
//! then the raw array. The reader accepts float64 and float32 in either byte order and C or
//! Fortran order, and returns every array as f64 in C order. Everything else is an error
//! naming the member: other dtypes, a shape whose byte count disagrees with the member's
//! size (checked before anything is allocated, and the read itself is bounded by the shape,
//! since the archive's declared size can lie too), duplicate members, truncated or corrupt
//! data (zip's CRC is checked). An archive holds at most [`MAX_NPZ_VALUES`] values, all
//! members together, checked against the sizes its directory declares before anything is
//! inflated and against each member's shape before its data is; the values are reserved
//! fallibly, so an allocation that fails is an error naming the member, never an abort.
use crate::error::{Error, Result};
use std::collections::BTreeSet;
use std::io::{Read, Seek, Write};
use std::path::Path;

/// The npy magic string.
const MAGIC: &[u8; 6] = b"\x93NUMPY";
/// Longest header accepted; numpy itself refuses headers over 10,000 bytes unless told.
pub(crate) const MAX_HEADER: usize = 100_000;
/// Deflate cannot expand data by more than about 1032:1, so a member that claims more
/// uncompressed bytes per compressed byte than this is lying (or a zip bomb).
pub(crate) const MAX_DEFLATE_RATIO: u64 = 1040;
/// Bytes converted per read: the raw bytes of a member are never held whole.
const CHUNK: usize = 1 << 16;

/// The most values one archive may hold, all members together: 2^27, 1 GiB as f64.
///
/// Generous for a dataset of this CPU trainer: a 7-joint arm's q, qd, qdd and tau logged at
/// 1 kHz for 80 minutes are 134 M values, the shipped character dataset about 0.1 M. The
/// bound exists because an archive's size says nothing about its contents: deflate expands
/// up to about 1032:1, so a 1.5 MB member inflated to 1.5 GB and `delan eval`, which holds
/// a few copies of a dataset, peaked at 4.7 GB (and aborted under a 2.5 GB cap). At this
/// bound a dataset stays within a few GiB however it was compressed.
pub const MAX_NPZ_VALUES: usize = 1 << 27;

/// A float dtype the reader accepts: element size and byte order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FloatDtype {
    /// `<f8` / `>f8`.
    F64 { little_endian: bool },
    /// `<f4` / `>f4`.
    F32 { little_endian: bool },
}

impl FloatDtype {
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            FloatDtype::F64 { .. } => 8,
            FloatDtype::F32 { .. } => 4,
        }
    }

    fn decode(self, b: &[u8]) -> f64 {
        match self {
            FloatDtype::F64 { little_endian } => {
                let a: [u8; 8] = b.try_into().expect("8-byte chunk");
                if little_endian {
                    f64::from_le_bytes(a)
                } else {
                    f64::from_be_bytes(a)
                }
            }
            FloatDtype::F32 { little_endian } => {
                let a: [u8; 4] = b.try_into().expect("4-byte chunk");
                f64::from(if little_endian {
                    f32::from_le_bytes(a)
                } else {
                    f32::from_be_bytes(a)
                })
            }
        }
    }
}

/// The parsed header of one `.npy` array.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NpyHeader {
    pub dtype: FloatDtype,
    pub fortran_order: bool,
    pub shape: Vec<usize>,
    /// Bytes before the data: magic, version, length field and header.
    pub preamble_len: usize,
}

impl NpyHeader {
    /// Number of elements, the product of the shape, or `None` if it overflows usize.
    pub fn count(&self) -> Option<usize> {
        self.shape
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(d))
    }

    /// Bytes of data, count * itemsize, or `None` on overflow.
    pub fn data_len(&self) -> Option<usize> {
        self.count()?.checked_mul(self.dtype.size())
    }
}

/// One array of an archive: its shape and its values as f64 in C (row-major) order.
#[derive(Clone, Debug, PartialEq)]
pub struct NpyArray {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

/// A Python literal as it appears in an npy header.
#[derive(Clone, Debug, PartialEq)]
enum Literal {
    Str(String),
    Bool(bool),
    Int(u64),
    Tuple(Vec<Literal>),
    List(Vec<Literal>),
    Dict(Vec<(Literal, Literal)>),
}

/// A strict recursive-descent parser for the literals numpy writes: dicts, tuples, lists,
/// quoted strings, True/False and non-negative integers (optionally with Python 2's `L`).
struct Parser<'a> {
    s: &'a [u8],
    i: usize,
    depth: usize,
}

impl<'a> Parser<'a> {
    fn skip_ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }

    fn peek(&mut self) -> Option<u8> {
        self.skip_ws();
        self.s.get(self.i).copied()
    }

    fn expect(&mut self, c: u8) -> std::result::Result<(), String> {
        match self.peek() {
            Some(x) if x == c => {
                self.i += 1;
                Ok(())
            }
            Some(x) => Err(format!(
                "expected '{}' at byte {}, found '{}'",
                c as char,
                self.i,
                (x as char).escape_default()
            )),
            None => Err(format!("expected '{}', header ended", c as char)),
        }
    }

    /// Items up to `close`, separated by commas, a trailing comma allowed.
    fn items<T>(
        &mut self,
        close: u8,
        mut item: impl FnMut(&mut Self) -> std::result::Result<T, String>,
    ) -> std::result::Result<Vec<T>, String> {
        let mut out = Vec::new();
        loop {
            if self.peek() == Some(close) {
                self.i += 1;
                return Ok(out);
            }
            out.push(item(self)?);
            match self.peek() {
                Some(b',') => self.i += 1,
                Some(c) if c == close => {}
                _ => {
                    return Err(format!(
                        "expected ',' or '{}' at byte {}",
                        close as char, self.i
                    ))
                }
            }
        }
    }

    fn value(&mut self) -> std::result::Result<Literal, String> {
        self.depth += 1;
        if self.depth > 32 {
            return Err("header nested too deeply".into());
        }
        let v = match self.peek() {
            Some(b'{') => {
                self.i += 1;
                Literal::Dict(self.items(b'}', |p| {
                    let k = p.value()?;
                    p.expect(b':')?;
                    Ok((k, p.value()?))
                })?)
            }
            Some(b'(') => {
                self.i += 1;
                Literal::Tuple(self.items(b')', Self::value)?)
            }
            Some(b'[') => {
                self.i += 1;
                Literal::List(self.items(b']', Self::value)?)
            }
            Some(q @ (b'\'' | b'"')) => {
                self.i += 1;
                let start = self.i;
                while self.i < self.s.len() && self.s[self.i] != q {
                    if self.s[self.i] == b'\\' {
                        return Err("escapes in header strings are not supported".into());
                    }
                    self.i += 1;
                }
                if self.i >= self.s.len() {
                    return Err("unterminated string in header".into());
                }
                let text = std::str::from_utf8(&self.s[start..self.i])
                    .map_err(|_| "header string is not UTF-8".to_string())?
                    .to_string();
                self.i += 1;
                Literal::Str(text)
            }
            Some(c) if c.is_ascii_digit() => {
                let start = self.i;
                while self.i < self.s.len() && self.s[self.i].is_ascii_digit() {
                    self.i += 1;
                }
                let digits = std::str::from_utf8(&self.s[start..self.i]).expect("ascii digits");
                let n = digits
                    .parse::<u64>()
                    .map_err(|_| format!("integer {digits} in header is too large"))?;
                if self.s.get(self.i) == Some(&b'L') {
                    self.i += 1;
                }
                Literal::Int(n)
            }
            Some(_) if self.s[self.i..].starts_with(b"True") => {
                self.i += 4;
                Literal::Bool(true)
            }
            Some(_) if self.s[self.i..].starts_with(b"False") => {
                self.i += 5;
                Literal::Bool(false)
            }
            Some(c) => {
                return Err(format!(
                    "unexpected '{}' at byte {}",
                    (c as char).escape_default(),
                    self.i
                ))
            }
            None => return Err("header ended early".into()),
        };
        self.depth -= 1;
        Ok(v)
    }
}

/// The numpy name of a dtype string, for error messages: `<i8` -> `int64`.
fn dtype_name(descr: &str) -> String {
    let body = descr.trim_start_matches(['<', '>', '=', '|']);
    let (kind, size) = body.split_at(body.len().min(1));
    let bits = size.parse::<usize>().map(|s| s * 8).ok();
    let name = match (kind, bits) {
        ("b", _) => "bool".to_string(),
        ("i", Some(b)) => format!("int{b}"),
        ("u", Some(b)) => format!("uint{b}"),
        ("f", Some(b)) => format!("float{b}"),
        ("c", Some(b)) => format!("complex{b}"),
        ("U", _) => "unicode string".into(),
        ("S", _) | ("a", _) => "byte string".into(),
        ("O", _) => "Python object".into(),
        ("V", _) => "raw bytes (void)".into(),
        ("M", _) => "datetime".into(),
        ("m", _) => "timedelta".into(),
        _ => "unknown".into(),
    };
    format!("'{descr}' ({name})")
}

fn parse_descr(descr: &str) -> std::result::Result<FloatDtype, String> {
    let unsupported = || {
        format!(
            "dtype {} is not supported (float64 or float32 only)",
            dtype_name(descr)
        )
    };
    let (little_endian, body) = match descr.as_bytes().first() {
        Some(b'<') => (true, &descr[1..]),
        Some(b'>') => (false, &descr[1..]),
        Some(b'=') => (cfg!(target_endian = "little"), &descr[1..]),
        _ => return Err(unsupported()),
    };
    match body {
        "f8" => Ok(FloatDtype::F64 { little_endian }),
        "f4" => Ok(FloatDtype::F32 { little_endian }),
        _ => Err(unsupported()),
    }
}

/// Parses the preamble of an npy stream: magic, version (1.0, 2.0 or 3.0), header length and
/// the header dict with exactly the keys `descr`, `fortran_order` and `shape`.
pub fn parse_header(r: &mut impl Read) -> std::result::Result<NpyHeader, String> {
    let mut start = [0u8; 8];
    r.read_exact(&mut start)
        .map_err(|_| "shorter than an npy preamble".to_string())?;
    if &start[..6] != MAGIC {
        return Err("not an .npy array (bad magic)".into());
    }
    let (major, minor) = (start[6], start[7]);
    let (header_len, field_len) = match major {
        1 => {
            let mut b = [0u8; 2];
            r.read_exact(&mut b)
                .map_err(|_| "npy header length missing".to_string())?;
            (u16::from_le_bytes(b) as usize, 2)
        }
        2 | 3 => {
            let mut b = [0u8; 4];
            r.read_exact(&mut b)
                .map_err(|_| "npy header length missing".to_string())?;
            (u32::from_le_bytes(b) as usize, 4)
        }
        _ => {
            return Err(format!(
                "npy format version {major}.{minor} is not supported"
            ))
        }
    };
    if minor != 0 {
        return Err(format!(
            "npy format version {major}.{minor} is not supported"
        ));
    }
    if header_len > MAX_HEADER {
        return Err(format!(
            "npy header of {header_len} bytes exceeds the {MAX_HEADER}-byte limit"
        ));
    }
    let mut header = vec![0u8; header_len];
    r.read_exact(&mut header)
        .map_err(|_| format!("npy header truncated (expected {header_len} bytes)"))?;
    if major < 3 && !header.is_ascii() {
        return Err("npy header is not ASCII".into());
    }
    let mut p = Parser {
        s: &header,
        i: 0,
        depth: 0,
    };
    let dict = match p.value()? {
        Literal::Dict(d) => d,
        _ => return Err("npy header is not a dict".into()),
    };
    if p.peek().is_some() {
        return Err(format!(
            "unexpected bytes after the header dict at byte {}",
            p.i
        ));
    }
    let mut descr = None;
    let mut fortran = None;
    let mut shape = None;
    for (k, v) in dict {
        let Literal::Str(key) = k else {
            return Err("npy header has a non-string key".into());
        };
        let slot_taken = match key.as_str() {
            "descr" => descr.replace(v).is_some(),
            "fortran_order" => fortran.replace(v).is_some(),
            "shape" => shape.replace(v).is_some(),
            other => return Err(format!("npy header has an unknown key '{other}'")),
        };
        if slot_taken {
            return Err(format!("npy header repeats the key '{key}'"));
        }
    }
    let dtype = match descr {
        Some(Literal::Str(s)) => parse_descr(&s)?,
        Some(Literal::List(_)) => {
            return Err("structured dtype (a record array) is not supported".into())
        }
        Some(_) => return Err("npy header 'descr' is not a dtype string".into()),
        None => return Err("npy header lacks 'descr'".into()),
    };
    let fortran_order = match fortran {
        Some(Literal::Bool(b)) => b,
        Some(_) => return Err("npy header 'fortran_order' is not True or False".into()),
        None => return Err("npy header lacks 'fortran_order'".into()),
    };
    let shape = match shape {
        Some(Literal::Tuple(dims)) => dims
            .into_iter()
            .map(|d| match d {
                Literal::Int(n) => usize::try_from(n)
                    .map_err(|_| format!("dimension {n} does not fit this machine")),
                _ => Err("npy header 'shape' holds a non-integer".to_string()),
            })
            .collect::<std::result::Result<Vec<usize>, String>>()?,
        Some(_) => return Err("npy header 'shape' is not a tuple".into()),
        None => return Err("npy header lacks 'shape'".into()),
    };
    Ok(NpyHeader {
        dtype,
        fortran_order,
        shape,
        preamble_len: 8 + field_len + header_len,
    })
}

/// Reads the data of an npy stream whose header is `h`: exactly `h.data_len()` bytes,
/// converted chunk by chunk (the raw bytes are never held whole), then a check that the
/// stream ends there. Fortran-ordered data is returned in C order.
///
/// The output is reserved whole, fallibly, before the first read: one allocation of the
/// exact size (growing by doubling would peak at twice that), and one that fails is an
/// error, not an abort.
fn read_data(r: &mut impl Read, h: &NpyHeader) -> std::result::Result<Vec<f64>, String> {
    let count = h.count().ok_or("shape overflows the address space")?;
    let item = h.dtype.size();
    let mut out = reserve(count)?;
    let mut buf = vec![0u8; CHUNK];
    let mut left = count;
    while left > 0 {
        let n = left.min(CHUNK / item);
        let bytes = &mut buf[..n * item];
        let mut got = 0;
        while got < bytes.len() {
            match r.read(&mut bytes[got..]) {
                Ok(0) => {
                    return Err(format!(
                    "data truncated: the shape {:?} needs {count} values, the member ends after {}",
                    h.shape,
                    count - left + got / item
                ))
                }
                Ok(k) => got += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => return Err(format!("cannot read data: {e}")),
            }
        }
        out.extend(bytes.chunks_exact(item).map(|c| h.dtype.decode(c)));
        left -= n;
    }
    // A zero-length read at the end is also what makes zip verify the member's CRC.
    let mut extra = [0u8; 1];
    match r.read(&mut extra) {
        Ok(0) => {}
        Ok(_) => {
            return Err(format!(
                "member holds more bytes than its shape {:?} needs",
                h.shape
            ))
        }
        Err(e) => return Err(format!("cannot read data: {e}")),
    }
    if h.fortran_order && h.shape.len() > 1 {
        let mut c = reserve(count)?;
        fortran_to_c_into(&out, &h.shape, &mut c);
        out = c;
    }
    Ok(out)
}

/// An empty vector with room for exactly `count` values, or an error saying how much could
/// not be allocated (the caller names the member).
fn reserve(count: usize) -> std::result::Result<Vec<f64>, String> {
    let mut v = Vec::new();
    v.try_reserve_exact(count).map_err(|e| {
        format!(
            "cannot allocate {count} values ({} bytes) for the data: {e} (within the bound \
             of {MAX_NPZ_VALUES} values an archive may hold, but more than this process can \
             allocate now)",
            count.saturating_mul(8)
        )
    })?;
    Ok(v)
}

/// Reorders a column-major (Fortran) array of `shape` into row-major (C) order.
pub fn fortran_to_c(data: &[f64], shape: &[usize]) -> Vec<f64> {
    let mut out = Vec::with_capacity(data.len());
    fortran_to_c_into(data, shape, &mut out);
    out
}

/// [`fortran_to_c`] appending to `out`, which the caller has reserved.
fn fortran_to_c_into(data: &[f64], shape: &[usize], out: &mut Vec<f64>) {
    let k = shape.len();
    // Fortran strides: the first index varies fastest.
    let mut fstride = vec![1usize; k];
    for d in 1..k {
        fstride[d] = fstride[d - 1] * shape[d - 1];
    }
    let mut idx = vec![0usize; k];
    for _ in 0..data.len() {
        let off: usize = idx.iter().zip(&fstride).map(|(i, s)| i * s).sum();
        out.push(data[off]);
        // Advance the C-order multi-index: the last index varies fastest.
        for d in (0..k).rev() {
            idx[d] += 1;
            if idx[d] < shape[d] {
                break;
            }
            idx[d] = 0;
        }
    }
}

/// Reads one `.npy` stream of `declared_len` bytes (when known): the header's shape must
/// account for exactly that many bytes and hold at most [`MAX_NPZ_VALUES`] values, both
/// checked before the data is read.
pub fn read_npy(
    r: &mut impl Read,
    declared_len: Option<u64>,
) -> std::result::Result<NpyArray, String> {
    read_npy_bounded(r, declared_len, MAX_NPZ_VALUES, 0)
}

/// [`read_npy`] of a member that may hold at most `budget` values, what is left of
/// [`MAX_NPZ_VALUES`] after the `earlier` values of the archive's earlier members.
fn read_npy_bounded(
    r: &mut impl Read,
    declared_len: Option<u64>,
    budget: usize,
    earlier: usize,
) -> std::result::Result<NpyArray, String> {
    let h = parse_header(r)?;
    let data_len = h
        .data_len()
        .ok_or_else(|| format!("shape {:?} overflows the address space", h.shape))?;
    if let Some(len) = declared_len {
        let need = (h.preamble_len as u64).saturating_add(data_len as u64);
        if need != len {
            return Err(format!(
                "shape {:?} of {} needs {need} bytes, but the member has {len}",
                h.shape,
                match h.dtype {
                    FloatDtype::F64 { .. } => "float64",
                    FloatDtype::F32 { .. } => "float32",
                },
            ));
        }
    }
    let count = h.count().expect("data_len is count * itemsize");
    if count > budget {
        return Err(format!(
            "shape {:?} holds {count} values, more than the {budget} left of the \
             {MAX_NPZ_VALUES} values an archive may hold ({earlier} in earlier members)",
            h.shape
        ));
    }
    let data = read_data(r, &h)?;
    Ok(NpyArray {
        shape: h.shape,
        data,
    })
}

/// Reads every member of an `.npz` archive in archive order, named as numpy's `np.load`
/// names them (the member name without its `.npy` suffix).
pub fn read_npz(path: impl AsRef<Path>) -> Result<Vec<(String, NpyArray)>> {
    let path = path.as_ref();
    let file = std::fs::File::open(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    read_npz_from(std::io::BufReader::new(file), path)
}

/// [`read_npz`] from any seekable reader; `path` names the archive in errors.
pub fn read_npz_from<R: Read + Seek>(reader: R, path: &Path) -> Result<Vec<(String, NpyArray)>> {
    let err = |reason: String| Error::Npz {
        path: path.to_path_buf(),
        reason,
    };
    let mut zip =
        zip::ZipArchive::new(reader).map_err(|e| err(format!("not a zip archive: {e}")))?;
    if zip.has_duplicate_names() {
        // zip keeps one entry per name; the local headers, read in order, show which repeats.
        let mut reader = zip.into_inner();
        let mut seen = BTreeSet::new();
        let mut dup = None;
        if reader.seek(std::io::SeekFrom::Start(0)).is_ok() {
            while let Ok(Some(f)) = zip::read::read_zipfile_from_stream(&mut reader) {
                let name = String::from_utf8_lossy(f.name_raw()).into_owned();
                if !seen.insert(name.clone()) {
                    dup = Some(name);
                    break;
                }
            }
        }
        return Err(err(match dup {
            Some(n) => format!("member '{n}' appears more than once"),
            None => "a member name appears more than once".into(),
        }));
    }
    // Before anything is inflated: the sizes the central directory declares. A member holds
    // at most 8 bytes per value after its preamble, so more bytes than this in all are more
    // values than MAX_NPZ_VALUES, and a bomb stops here having allocated nothing. (A member
    // that declares less than it holds is caught by its own read; archives whose sizes sit in
    // data descriptors declare none, and get the per-member bound below alone.)
    let preamble = (MAGIC.len() + 2 + 4 + MAX_HEADER) as u128;
    let most = MAX_NPZ_VALUES as u128 * 8 + zip.len() as u128 * preamble;
    if let Some(total) = zip.decompressed_size().filter(|&t| t > most) {
        return Err(err(format!(
            "its {} members inflate to {total} bytes, more than the {most} that \
             {MAX_NPZ_VALUES} values (the most an archive may hold, 8 bytes each) and their \
             headers occupy",
            zip.len()
        )));
    }
    let mut out: Vec<(String, NpyArray)> = Vec::with_capacity(zip.len());
    let mut keys = BTreeSet::new();
    // Values of the members read so far, against MAX_NPZ_VALUES.
    let mut values = 0usize;
    for i in 0..zip.len() {
        // Local and central headers must agree (name, sizes, CRC): a damaged directory
        // entry must not rename or resize a member unnoticed.
        let opts = zip::read::ZipReadOptions::new().enforce_header_consistency(true);
        let mut member = zip
            .by_index_with_options(i, opts)
            .map_err(|e| err(format!("member {i}: {e}")))?;
        let name = member
            .name()
            .map(|n| n.into_owned())
            .unwrap_or_else(|_| String::from_utf8_lossy(member.name_raw()).into_owned());
        if member.is_dir() {
            continue;
        }
        let merr = |reason: String| err(format!("member '{name}': {reason}"));
        if member.encrypted() {
            return Err(merr("encrypted members are not supported".into()));
        }
        let size = member.size();
        match member.compression() {
            zip::CompressionMethod::Stored => {
                if member.compressed_size() != size {
                    return Err(merr(format!(
                        "stored member claims {size} bytes but occupies {}",
                        member.compressed_size()
                    )));
                }
            }
            zip::CompressionMethod::Deflated => {
                let bound = member
                    .compressed_size()
                    .saturating_mul(MAX_DEFLATE_RATIO)
                    .saturating_add(1024);
                if size > bound {
                    return Err(merr(format!(
                        "claims {size} bytes from {} compressed, more than deflate can expand to",
                        member.compressed_size()
                    )));
                }
            }
            other => {
                return Err(merr(format!(
                    "compression method {other} is not supported (numpy writes stored or deflate)"
                )))
            }
        }
        // The header's shape must match the declared size and fit what is left of the
        // bound, both checked when only the header is inflated: a bomb within the ratio
        // check stops there.
        let budget = MAX_NPZ_VALUES - values;
        let array = read_npy_bounded(&mut member, Some(size), budget, values).map_err(merr)?;
        values += array.data.len();
        let key = name.strip_suffix(".npy").unwrap_or(&name).to_string();
        if !keys.insert(key.clone()) {
            return Err(merr(format!("a second member is also named '{key}'")));
        }
        out.push((key, array));
    }
    Ok(out)
}

/// The bytes of an npy version 1.0 array: `<f8`, C order, the header padded with spaces to a
/// multiple of 64 bytes as numpy pads it.
pub fn npy_bytes(shape: &[usize], data: &[f64]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_txt = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut header = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape_txt}, }}");
    let total = MAGIC.len() + 2 + 2 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len() * 8);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// Writes `members` (name without `.npy`, shape, C-order values) as an `.npz` that numpy's
/// `np.load` reads: deflated like `np.savez_compressed` or stored like `np.savez`. The file
/// is written beside `path` and renamed into place, so a failed write leaves no half file.
pub fn write_npz(
    path: impl AsRef<Path>,
    members: &[(String, Vec<usize>, &[f64])],
    compress: bool,
) -> Result<()> {
    let path = path.as_ref();
    let io = |source: std::io::Error| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let zerr = |e: zip::result::ZipError| Error::Npz {
        path: path.to_path_buf(),
        reason: e.to_string(),
    };
    // Through the one atomic writer of every output (temporary beside the target, fsync,
    // rename): a failure or a kill leaves the old file, and a dead writer's temporary is
    // swept by the next output check of the same path.
    let file = crate::io::artifact::AtomicFile::create(path)?;
    let mut zip = zip::ZipWriter::new(file);
    let method = if compress {
        zip::CompressionMethod::Deflated
    } else {
        zip::CompressionMethod::Stored
    };
    for (name, shape, data) in members {
        let count: usize = shape.iter().product();
        if count != data.len() {
            return Err(Error::Config(format!(
                "member '{name}': shape {shape:?} holds {count} values, got {}",
                data.len()
            )));
        }
        let bytes = npy_bytes(shape, data);
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(method)
            .large_file(bytes.len() as u64 >= u32::MAX as u64);
        zip.start_file(format!("{name}.npy"), opts).map_err(zerr)?;
        zip.write_all(&bytes).map_err(io)?;
    }
    zip.finish().map_err(zerr)?.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(header: &str, data: &[u8]) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&[1, 0]);
        out.extend_from_slice(&(header.len() as u16).to_le_bytes());
        out.extend_from_slice(header.as_bytes());
        out.extend_from_slice(data);
        out
    }

    fn read(bytes: &[u8]) -> std::result::Result<NpyArray, String> {
        read_npy(&mut &bytes[..], Some(bytes.len() as u64))
    }

    #[test]
    fn round_trip_of_our_own_bytes() {
        let v = [1.5, -2.0, 3.25, 1e-300, 7.0, 8.0];
        for shape in [vec![6], vec![2, 3], vec![1, 2, 3]] {
            let b = npy_bytes(&shape, &v);
            // numpy aligns the data to 64 bytes.
            assert_eq!((b.len() - 48) % 64, 0);
            let a = read(&b).unwrap();
            assert_eq!(a.shape, shape);
            assert_eq!(a.data, v);
        }
        let scalar = read(&npy_bytes(&[], &[4.0])).unwrap();
        assert_eq!((scalar.shape, scalar.data), (vec![], vec![4.0]));
    }

    #[test]
    fn float32_big_endian_and_fortran_order() {
        let vals: [f32; 6] = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let be: Vec<u8> = vals.iter().flat_map(|v| v.to_be_bytes()).collect();
        let a = read(&npy(
            "{'descr': '>f4', 'fortran_order': True, 'shape': (2, 3), }\n",
            &be,
        ))
        .unwrap();
        // Column-major [1 2 3 4 5 6] of a 2x3 matrix is [[1 3 5], [2 4 6]].
        assert_eq!(a.data, vec![1.0, 3.0, 5.0, 2.0, 4.0, 6.0]);
        let be8: Vec<u8> = [0.1f64, 0.2].iter().flat_map(|v| v.to_be_bytes()).collect();
        let b = read(&npy(
            "{'shape': (2,), 'descr': '>f8', 'fortran_order': False}",
            &be8,
        ))
        .unwrap();
        assert_eq!(b.data, vec![0.1, 0.2]);
    }

    #[test]
    fn fortran_to_c_of_three_dimensions_matches_index_arithmetic() {
        let shape = [2, 3, 4];
        // f[i + 2 j + 6 k] holds the value 100 i + 10 j + k.
        let mut f = vec![0.0; 24];
        for i in 0..2 {
            for j in 0..3 {
                for k in 0..4 {
                    f[i + 2 * j + 6 * k] = (100 * i + 10 * j + k) as f64;
                }
            }
        }
        let c = fortran_to_c(&f, &shape);
        for i in 0..2 {
            for j in 0..3 {
                for k in 0..4 {
                    assert_eq!(c[12 * i + 4 * j + k], (100 * i + 10 * j + k) as f64);
                }
            }
        }
    }

    #[test]
    fn hostile_headers_are_errors_not_panics() {
        let ok = "{'descr': '<f8', 'fortran_order': False, 'shape': (2,), }";
        let data = [0u8; 16];
        let cases: Vec<(String, &str)> = vec![
            (ok.replace("<f8", "<i8"), "'<i8' (int64)"),
            (ok.replace("<f8", "|b1"), "(bool)"),
            (ok.replace("<f8", "<f2"), "(float16)"),
            (ok.replace("<f8", "<c16"), "(complex128)"),
            (ok.replace("<f8", "<U3"), "unicode"),
            (ok.replace("'<f8'", "[('a', '<f8')]"), "structured"),
            (ok.replace("(2,)", "(36028797018963968,)"), "needs"),
            (ok.replace("(2,)", "(1152921504606846976, 16)"), "overflows"),
            (
                ok.replace("(2,)", "(99999999999999999999999,)"),
                "too large",
            ),
            (
                ok.replace("(2,)", "(3,)"),
                "needs 91 bytes, but the member has 83",
            ),
            (ok.replace("False", "0"), "fortran_order"),
            (ok.replace("'shape'", "'shap'"), "unknown key 'shap'"),
            (
                ok.replace(", }", ", 'descr': '<f8'}"),
                "repeats the key 'descr'",
            ),
            (ok.replace("}", ""), "ended"),
            (ok.replace("(2,)", "(-2,)"), "unexpected '-'"),
            ("[1, 2]".into(), "not a dict"),
            (format!("{ok} junk"), "after the header"),
            ("{'a': ".repeat(40), "nested"),
        ];
        for (header, needle) in cases {
            let e = read(&npy(&header, &data)).unwrap_err();
            assert!(e.contains(needle), "{header}: {e}");
        }
        assert!(read(b"\x93NUMPY\x09\x00")
            .unwrap_err()
            .contains("version 9.0"));
        assert!(read(b"PK\x03\x04....").unwrap_err().contains("magic"));
        assert!(read(b"\x93NU").unwrap_err().contains("preamble"));
        let mut long = MAGIC.to_vec();
        long.extend_from_slice(&[2, 0]);
        long.extend_from_slice(&u32::MAX.to_le_bytes());
        assert!(read(&long).unwrap_err().contains("limit"));
    }

    #[test]
    fn the_read_is_bounded_by_the_shape_not_the_declared_size() {
        let header = "{'descr': '<f8', 'fortran_order': False, 'shape': (4,), }";
        // The declared size agrees with the shape, the stream is shorter: truncated.
        let short = npy(header, &[0u8; 16]);
        let e = read_npy(&mut &short[..], Some(short.len() as u64 + 16)).unwrap_err();
        assert!(e.contains("truncated") && e.contains("after 2"), "{e}");
        // The stream is longer than the shape: reported, not ignored.
        let long = npy(header, &[0u8; 40]);
        let e = read_npy(&mut &long[..], None).unwrap_err();
        assert!(e.contains("more bytes"), "{e}");
    }
}
