//! Recordings of online runs (`delan online --record`, written by
//! `delan_control::mcap_log::Recorder`) read back as datasets: one trajectory per executed
//! trajectory. The reader checks every CRC, bounds every length before it allocates, and
//! recovers the complete records of a recording whose writer died.
//!
//! Channels (one JSON message per control step unless noted; `traj` is the execution index):
//! `/desired`, `/measured` ([`StateMsg`]), `/torque` ([`TorqueMsg`]), `/tracking_error`
//! ([`ErrorMsg`]), `/model_swap` ([`SwapMsg`], one per swap), `/trajectory`
//! ([`SummaryMsg`], one per executed trajectory). Log times are simulated time in ns.
use crate::dataset::{Trajectory, TrajectoryDataset};
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

/// `/desired` and `/measured`: a state per control step.
#[derive(Serialize, Deserialize)]
pub struct StateMsg {
    pub traj: usize,
    pub step: usize,
    pub t: f64,
    pub q: Vec<f64>,
    pub qd: Vec<f64>,
    pub qdd: Vec<f64>,
}

/// `/torque`: applied and feed-forward torque and the model version per control step.
#[derive(Serialize, Deserialize)]
pub struct TorqueMsg {
    pub traj: usize,
    pub step: usize,
    pub t: f64,
    pub applied: Vec<f64>,
    pub feedforward: Vec<f64>,
    pub model_version: u64,
}

/// `/tracking_error`: squared joint-position error per control step and its running sum.
#[derive(Serialize, Deserialize)]
pub struct ErrorMsg {
    pub traj: usize,
    pub step: usize,
    pub t: f64,
    pub squared_error: Vec<f64>,
    pub cumulative: f64,
}

/// `/model_swap`: one message per model swap.
#[derive(Serialize, Deserialize)]
pub struct SwapMsg {
    pub traj: usize,
    pub step: usize,
    pub t: f64,
    pub version: u64,
    pub epoch: usize,
    pub loss: f64,
}

/// `/trajectory`: one summary per executed trajectory.
#[derive(Serialize, Deserialize)]
pub struct SummaryMsg {
    pub traj: usize,
    pub label: String,
    pub phase: String,
    pub iteration: usize,
    pub samples: usize,
    pub dt: f64,
    pub n_dof: usize,
    pub tracking_error: f64,
    pub per_joint: Vec<f64>,
    pub deadline_misses: usize,
}

/// The channels of a recording, in the order the recorder registers them.
pub const TOPICS: [&str; 6] = [
    "/desired",
    "/measured",
    "/torque",
    "/tracking_error",
    "/model_swap",
    "/trajectory",
];

/// One executed trajectory read back from a recording.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordedTrajectory {
    /// Execution index.
    pub index: usize,
    pub label: String,
    pub phase: String,
    pub iteration: usize,
    pub n_dof: usize,
    pub dt: f64,
    pub q: Vec<f64>,
    pub qd: Vec<f64>,
    pub qdd: Vec<f64>,
    pub tau: Vec<f64>,
    pub tau_ff: Vec<f64>,
    pub tracking_error: f64,
}

/// Largest uncompressed chunk the reader accepts, bytes (the recorder writes 1 MiB chunks);
/// a larger size in a chunk header is damage, and believing it would allocate that much.
pub const MAX_CHUNK_BYTES: u64 = 256 << 20;

/// What [`read_recording`] could use of a recording that was cut short (no data end, no
/// footer: the writer died): the complete records before the cut.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Recovery {
    /// Size of the file, bytes.
    pub file_bytes: u64,
    /// Bytes up to the end of the last complete record: what was read.
    pub kept_bytes: u64,
    /// Complete chunks read.
    pub chunks: usize,
    /// Messages in them (and outside chunks).
    pub messages: usize,
    /// Executed trajectories recovered whole.
    pub trajectories: usize,
    /// Execution indices of trajectories that were cut (some steps or the summary missing),
    /// left out.
    pub dropped: Vec<usize>,
}

impl fmt::Display for Recovery {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "the recording was cut short (no footer): recovered {} complete chunks with {} \
             messages, {} of {} bytes; {} complete executed trajectories",
            self.chunks, self.messages, self.kept_bytes, self.file_bytes, self.trajectories
        )?;
        if !self.dropped.is_empty() {
            let ids: Vec<String> = self.dropped.iter().map(|i| i.to_string()).collect();
            write!(f, ", incomplete ones left out: {}", ids.join(", "))?;
        }
        Ok(())
    }
}

/// The executed trajectories of a recording and, if it was cut short, what was recovered.
#[derive(Clone, Debug, PartialEq)]
pub struct Recording {
    pub trajectories: Vec<RecordedTrajectory>,
    /// None for a complete recording.
    pub recovery: Option<Recovery>,
}

/// How a scan of the file's records ended.
enum ScanEnd {
    /// Data end record (its data-section CRC checked) and footer (summary CRC checked).
    Complete,
    /// The file ends before the data end record; `kept` bytes were complete records.
    Truncated { kept: usize },
}

/// Counts of what the scan read.
#[derive(Default)]
struct ScanCounts {
    chunks: usize,
    messages: usize,
}

fn u64_le(b: &[u8]) -> u64 {
    u64::from_le_bytes(b[..8].try_into().expect("8 bytes"))
}

/// A bounds-checked little-endian reader over one record's body. The records are parsed
/// here, not by `mcap::parse_record`: that one reserves a string's length as read from the
/// file before checking it against the record (4 GiB from one damaged length field).
struct Fields<'a>(&'a [u8]);

impl<'a> Fields<'a> {
    fn take(&mut self, n: usize) -> std::result::Result<&'a [u8], String> {
        if n > self.0.len() {
            return Err(format!(
                "a field of {n} bytes runs past the record ({} left)",
                self.0.len()
            ));
        }
        let (head, rest) = self.0.split_at(n);
        self.0 = rest;
        Ok(head)
    }

    fn u16(&mut self) -> std::result::Result<u16, String> {
        Ok(u16::from_le_bytes(
            self.take(2)?.try_into().expect("2 bytes"),
        ))
    }

    fn u32(&mut self) -> std::result::Result<u32, String> {
        Ok(u32::from_le_bytes(
            self.take(4)?.try_into().expect("4 bytes"),
        ))
    }

    fn u64(&mut self) -> std::result::Result<u64, String> {
        Ok(u64_le(self.take(8)?))
    }

    fn string(&mut self) -> std::result::Result<&'a str, String> {
        let n = self.u32()? as usize;
        std::str::from_utf8(self.take(n)?).map_err(|e| format!("a string is not UTF-8: {e}"))
    }
}

/// The parts of a chunk record this reader uses.
struct ChunkHead<'a> {
    uncompressed_size: u64,
    uncompressed_crc: u32,
    compression: &'a str,
    /// The compressed records.
    data: &'a [u8],
}

fn chunk_head(body: &[u8]) -> std::result::Result<ChunkHead<'_>, String> {
    let mut f = Fields(body);
    let _start_time = f.u64()?;
    let _end_time = f.u64()?;
    let uncompressed_size = f.u64()?;
    let uncompressed_crc = f.u32()?;
    let compression = f.string()?;
    let compressed_size = f.u64()?;
    let data = f.take(usize::try_from(compressed_size).unwrap_or(usize::MAX))?;
    Ok(ChunkHead {
        uncompressed_size,
        uncompressed_crc,
        compression,
        data,
    })
}

/// A channel or message record, the two this reader needs.
enum Item<'a> {
    Channel {
        id: u16,
        topic: &'a str,
    },
    Message {
        channel: u16,
        sequence: u32,
        data: &'a [u8],
    },
}

fn item(opcode: u8, body: &[u8]) -> std::result::Result<Option<Item<'_>>, String> {
    use mcap::records::op;
    let mut f = Fields(body);
    Ok(match opcode {
        op::CHANNEL => {
            let id = f.u16()?;
            let _schema = f.u16()?;
            let topic = f.string()?;
            Some(Item::Channel { id, topic })
        }
        op::MESSAGE => {
            let channel = f.u16()?;
            let sequence = f.u32()?;
            let _log_time = f.u64()?;
            let _publish_time = f.u64()?;
            Some(Item::Message {
                channel,
                sequence,
                data: f.0,
            })
        }
        _ => None,
    })
}

/// The records of a chunk, decompressed and checked against the chunk's size and CRC.
///
/// Decompression is streamed and stops one byte past the size the header states (at most
/// [`MAX_CHUNK_BYTES`]), so memory follows the real output, never a number read from the
/// file; the zstd window is capped at 16 MiB (the recorder's chunks are 1 MiB).
fn chunk_contents(header: &ChunkHead<'_>) -> std::result::Result<Vec<u8>, String> {
    use std::io::Read;
    let data = header.data;
    let want = header.uncompressed_size;
    let mut out = Vec::new();
    let read = match header.compression {
        "" => {
            out.extend_from_slice(&data[..data.len().min(want as usize + 1)]);
            Ok(out.len())
        }
        "zstd" => zstd::stream::read::Decoder::with_buffer(data)
            .and_then(|mut d| {
                d.window_log_max(24)?;
                Ok(d)
            })
            .and_then(|d| d.take(want + 1).read_to_end(&mut out)),
        "lz4" => lz4::Decoder::new(data).and_then(|d| d.take(want + 1).read_to_end(&mut out)),
        other => {
            return Err(format!(
                "compression '{other}' is not supported (zstd, lz4)"
            ))
        }
    };
    read.map_err(|e| format!("cannot decompress ({}): {e}", header.compression))?;
    if out.len() as u64 != want {
        return Err(format!(
            "decompresses to {}{} bytes, its header says {want}",
            out.len().min(want as usize),
            if out.len() as u64 > want { "+" } else { "" }
        ));
    }
    if header.uncompressed_crc != 0 {
        let calculated = crc32fast::hash(&out);
        if calculated != header.uncompressed_crc {
            return Err(format!(
                "CRC mismatch (stored {:08x}, computed {calculated:08x}): the chunk is damaged",
                header.uncompressed_crc
            ));
        }
    } else {
        return Err("has no CRC, so its data cannot be verified".into());
    }
    Ok(out)
}

/// Where a complete file's data section and summary end, read from its footer.
struct Layout {
    /// Offset of the data end record.
    data_end: usize,
    /// Offset of the footer record.
    footer: usize,
    /// Empty when the data-section CRC matches or is 0 (not stored); otherwise a note,
    /// starting with "; ", appended to the error of any damage found before the data end.
    crc_note: String,
}

/// Size of a data end record: opcode, length, data-section CRC.
const DATA_END_RECORD: usize = 1 + 8 + 4;
/// Size of a footer record: opcode, length 20, summary start, summary offset start, summary
/// CRC.
const FOOTER_RECORD: usize = 1 + 8 + 20;

/// The layout of `buf` if it is a complete MCAP file: one that ends with a footer record
/// and the end magic. A writer that dies never leaves those (the footer is written last),
/// so their presence means every length field before them must fit, and a record that runs
/// past the data end is damage, not a cut. `Ok(None)`: no end magic, the file was cut
/// short. An end magic without a well-formed footer, or a footer that points at no data
/// end record, is damage.
fn complete_layout(buf: &[u8]) -> std::result::Result<Option<Layout>, String> {
    use mcap::records::op;
    let magic = mcap::MAGIC.len();
    // A file without the start magic is not an MCAP at all, which the scan reports.
    if buf.len() < magic + FOOTER_RECORD + magic
        || !buf.starts_with(mcap::MAGIC)
        || !buf.ends_with(mcap::MAGIC)
    {
        return Ok(None);
    }
    let footer_at = buf.len() - magic - FOOTER_RECORD;
    if buf[footer_at] != op::FOOTER || u64_le(&buf[footer_at + 1..]) != 20 {
        return Err(format!(
            "the file ends with the MCAP end magic but holds no footer record before it (at \
             byte {footer_at}): the footer is damaged"
        ));
    }
    let footer = mcap::read::footer(buf).map_err(|e| format!("footer at byte {footer_at}: {e}"))?;
    // The data end record comes right before the summary section, or right before the
    // footer when there is no summary (summary start 0).
    let data_end = match footer.summary_start {
        0 => footer_at.checked_sub(DATA_END_RECORD),
        s => usize::try_from(s)
            .ok()
            .filter(|&s| s <= footer_at)
            .and_then(|s| s.checked_sub(DATA_END_RECORD)),
    }
    .filter(|&d| d >= magic && buf[d] == op::DATA_END)
    .ok_or_else(|| {
        format!(
            "the footer at byte {footer_at} (summary start {}) points at no data end record: \
             the file is damaged",
            footer.summary_start
        )
    })?;
    let stored = u32::from_le_bytes(
        buf[data_end + 9..data_end + 13]
            .try_into()
            .expect("4 bytes"),
    );
    let mut crc_note = String::new();
    if stored != 0 {
        let calculated = crc32fast::hash(&buf[..data_end]);
        if calculated != stored {
            crc_note = format!(
                "; the data section CRC does not match either (stored {stored:08x}, computed \
                 {calculated:08x})"
            );
        }
    }
    Ok(Some(Layout {
        data_end,
        footer: footer_at,
        crc_note,
    }))
}

/// Reads the records of an MCAP file in `buf` one by one, at known offsets, handing every
/// message to `on_message(topic, data)`. Checks what the mcap crate's streaming readers
/// leave unchecked: each chunk's CRC (an error names the chunk and its offset), the
/// data-section and summary CRCs, a sane uncompressed chunk size. In a file cut short
/// (`layout` None: no footer), a record that runs past the end of the file, or a file that
/// ends before its data end record, is a truncation, not an error: the scan returns what
/// came before it. In a complete file such a record is damage, named by its offset.
///
/// `bad` builds every error but the data-section CRC mismatch found at the data end record,
/// which `plain` builds (`bad` may append the layout's CRC note, which would repeat it).
fn scan(
    buf: &[u8],
    layout: Option<&Layout>,
    bad: &dyn Fn(String) -> Error,
    plain: &dyn Fn(String) -> Error,
    counts: &mut ScanCounts,
    on_message: &mut dyn FnMut(&str, &[u8]) -> Result<()>,
) -> Result<ScanEnd> {
    use mcap::records::op;
    if buf.len() < mcap::MAGIC.len() || &buf[..mcap::MAGIC.len()] != mcap::MAGIC {
        return Err(bad("not an MCAP file (no MCAP magic at the start)".into()));
    }
    let mut channels: BTreeMap<u16, String> = BTreeMap::new();
    // Channel and message records, at the top level or inside a chunk.
    let mut handle = |channels: &mut BTreeMap<u16, String>,
                      item: Option<Item<'_>>,
                      counts: &mut ScanCounts|
     -> Result<()> {
        match item {
            Some(Item::Channel { id, topic }) => {
                channels.insert(id, topic.to_string());
            }
            Some(Item::Message {
                channel,
                sequence,
                data,
            }) => {
                let topic = channels.get(&channel).ok_or_else(|| {
                    bad(format!(
                        "message {sequence} on channel {channel}, which no channel record \
                         defines"
                    ))
                })?;
                counts.messages += 1;
                on_message(topic, data)?;
            }
            None => {}
        }
        Ok(())
    };
    let mut pos = mcap::MAGIC.len();
    let mut data_end: Option<usize> = None;
    loop {
        // In a complete file the footer locates the data end record and itself: the records
        // before each must end exactly where it starts, so one that runs past it, or stops
        // short of it, has a damaged length.
        let (bound, next) = match (layout, data_end) {
            (Some(l), None) if pos < l.data_end => (l.data_end, Some(("data end", l.data_end))),
            (Some(l), None) => (l.data_end + DATA_END_RECORD, Some(("data end", l.data_end))),
            (Some(l), Some(_)) if pos < l.footer => (l.footer, Some(("footer", l.footer))),
            (Some(l), Some(_)) => (l.footer + FOOTER_RECORD, Some(("footer", l.footer))),
            (None, _) => (buf.len(), None),
        };
        let rest = bound - pos;
        if let (Some((what, at)), true) = (next, rest < 9) {
            return Err(bad(format!(
                "the records before the {what} record (at byte {at}) stop {rest} bytes short \
                 of it, at byte {pos}: the file is complete (its footer is there), so a length \
                 field is damaged"
            )));
        }
        if rest < 9 {
            return match data_end {
                // Everything of the data section is there and verified; only the summary
                // or footer is cut, which holds nothing this reader needs.
                Some(_) => Ok(ScanEnd::Complete),
                None => Ok(ScanEnd::Truncated { kept: pos }),
            };
        }
        let opcode = buf[pos];
        let len = u64_le(&buf[pos + 1..]);
        if len > (rest - 9) as u64 {
            if let Some((what, at)) = next {
                let name = match opcode {
                    op::CHUNK => format!("chunk {} at byte {pos}", counts.chunks),
                    _ => format!("record (opcode 0x{opcode:02x}) at byte {pos}"),
                };
                return Err(bad(format!(
                    "{name} claims {len} bytes, running past the {what} record at byte {at}: \
                     the file is complete (its footer is there), so the record's length is \
                     damaged (not a truncation)"
                )));
            }
            return match data_end {
                Some(_) => Ok(ScanEnd::Complete),
                None => Ok(ScanEnd::Truncated { kept: pos }),
            };
        }
        let end = pos + 9 + len as usize;
        let body = &buf[pos + 9..end];
        let at = |what: &str, e: &dyn fmt::Display| bad(format!("{what} at byte {pos}: {e}"));
        match opcode {
            op::FOOTER => {
                if body.len() < 20 {
                    return Err(at("footer", &"too short"));
                }
                let saved = u32::from_le_bytes(body[16..20].try_into().expect("4 bytes"));
                if let (Some(start), true) = (data_end, saved != 0) {
                    let calculated = crc32fast::hash(&buf[start..pos + 9 + 16]);
                    if calculated != saved {
                        return Err(at(
                            "summary section",
                            &format!(
                                "CRC mismatch (stored {saved:08x}, computed {calculated:08x}): \
                                 the file is damaged between bytes {start} and {end}"
                            ),
                        ));
                    }
                }
                if &buf[end..] != mcap::MAGIC {
                    return Err(at("footer", &"not followed by the MCAP end magic"));
                }
                return match data_end {
                    Some(_) => Ok(ScanEnd::Complete),
                    None => Err(at("footer", &"comes before any data end record")),
                };
            }
            _ if data_end.is_some() => {}
            op::DATA_END => {
                if body.len() < 4 {
                    return Err(at("data end record", &"too short"));
                }
                if let Some(l) = layout.filter(|l| l.data_end != pos) {
                    return Err(bad(format!(
                        "a data end record at byte {pos}, but the footer places it at byte {}: \
                         a length field before it is damaged",
                        l.data_end
                    )));
                }
                let saved = u32::from_le_bytes(body[..4].try_into().expect("4 bytes"));
                let calculated = crc32fast::hash(&buf[..pos]);
                if saved != 0 && calculated != saved {
                    return Err(plain(format!(
                        "data end record at byte {pos}: data section CRC mismatch (stored \
                         {saved:08x}, computed {calculated:08x}): the file is damaged before \
                         byte {pos}"
                    )));
                }
                data_end = Some(end);
            }
            op::CHUNK => {
                let index = counts.chunks;
                let chunk_err = |e: &dyn fmt::Display| {
                    bad(format!("chunk {index} at byte {pos} ({len} bytes): {e}"))
                };
                let head = chunk_head(body).map_err(|e| chunk_err(&e))?;
                if head.uncompressed_size > MAX_CHUNK_BYTES {
                    return Err(chunk_err(&format!(
                        "claims {} bytes uncompressed, more than the limit {MAX_CHUNK_BYTES}",
                        head.uncompressed_size
                    )));
                }
                let records = chunk_contents(&head).map_err(|e| chunk_err(&e))?;
                let mut at_rec = 0;
                while at_rec < records.len() {
                    let rest = records.len() - at_rec;
                    if rest < 9 {
                        return Err(chunk_err(&"ends inside a record header"));
                    }
                    let op_in = records[at_rec];
                    let len_in = u64_le(&records[at_rec + 1..]);
                    if len_in > (rest - 9) as u64 {
                        return Err(chunk_err(&format!(
                            "record at chunk byte {at_rec} claims {len_in} bytes, {} remain",
                            rest - 9
                        )));
                    }
                    let body_in = &records[at_rec + 9..at_rec + 9 + len_in as usize];
                    let parsed = item(op_in, body_in)
                        .map_err(|e| chunk_err(&format!("record at chunk byte {at_rec}: {e}")))?;
                    handle(&mut channels, parsed, counts)?;
                    at_rec += 9 + len_in as usize;
                }
                counts.chunks += 1;
            }
            op::CHANNEL | op::MESSAGE => {
                let parsed = item(opcode, body).map_err(|e| at("record", &e))?;
                handle(&mut channels, parsed, counts)?;
            }
            // Header, schemas, metadata, message indexes, attachments: not needed to rebuild
            // the trajectories (and covered by the data-section CRC when the file is complete).
            _ => {}
        }
        pos = end;
    }
}

/// One executed trajectory's messages as read, by step.
#[derive(Default)]
struct Partial {
    measured: BTreeMap<usize, StateMsg>,
    torque: BTreeMap<usize, TorqueMsg>,
    summary: Option<SummaryMsg>,
}

impl Partial {
    /// The trajectory if it is complete: a summary and, for every announced step, one
    /// measured and one torque message with `n_dof` joints each. Otherwise why not.
    fn assemble(self, index: usize) -> std::result::Result<RecordedTrajectory, String> {
        let s = self
            .summary
            .ok_or_else(|| format!("trajectory {index} has no summary (cut short?)"))?;
        let n = s.n_dof;
        if self.measured.len() != s.samples || self.torque.len() != s.samples {
            return Err(format!(
                "trajectory {index} ('{}'): {} samples announced, {} measured / {} torque \
                 messages found",
                s.label,
                s.samples,
                self.measured.len(),
                self.torque.len()
            ));
        }
        if n == 0 {
            return Err(format!("trajectory {index} ('{}'): 0 joints", s.label));
        }
        if !(s.dt.is_finite() && s.dt > 0.0) {
            return Err(format!(
                "trajectory {index} ('{}'): step {} s",
                s.label, s.dt
            ));
        }
        let mut r = RecordedTrajectory {
            index,
            label: s.label,
            phase: s.phase,
            iteration: s.iteration,
            n_dof: n,
            dt: s.dt,
            q: Vec::new(),
            qd: Vec::new(),
            qdd: Vec::new(),
            tau: Vec::new(),
            tau_ff: Vec::new(),
            tracking_error: s.tracking_error,
        };
        for (k, ((sm, m), (st, t))) in self.measured.into_iter().zip(self.torque).enumerate() {
            if sm != k || st != k {
                return Err(format!("trajectory {index}: step {k} is missing"));
            }
            let lens = [m.q.len(), m.qd.len(), m.qdd.len(), t.applied.len()];
            if lens.iter().any(|l| *l != n) || t.feedforward.len() != n {
                return Err(format!(
                    "trajectory {index}: step {k} does not have {n} joints"
                ));
            }
            r.q.extend(m.q);
            r.qd.extend(m.qd);
            r.qdd.extend(m.qdd);
            r.tau.extend(t.applied);
            r.tau_ff.extend(t.feedforward);
        }
        Ok(r)
    }
}

/// Reads every executed trajectory of a recording, in execution order.
///
/// Errors: a file that is not an MCAP, a chunk whose CRC does not match its data (the error
/// names the chunk and its byte offset), a data-section or summary CRC mismatch, a bad
/// message, a trajectory with missing samples in a complete recording. A recording that was
/// cut short (the writer died: no data end record, no footer) is read up to its last
/// complete record; trajectories cut in the middle are left out and
/// [`Recording::recovery`] says how much was recovered. A complete recording (its footer and
/// end magic are there) is never taken for one cut short: a record whose length runs past
/// its data end record is damage, and the error names the record, its offset and whether
/// the data-section CRC fails too.
pub fn read_recording(path: impl AsRef<Path>) -> Result<Recording> {
    let path = path.as_ref();
    let buf = crate::bounds::read_file(path, crate::bounds::MAX_LOG_BYTES)?;
    parse_recording(&buf, path)
}

/// [`read_recording`] of bytes already in memory; `path` only names them in errors.
pub fn parse_recording(buf: &[u8], path: &Path) -> Result<Recording> {
    let plain = |reason: String| Error::Recording {
        path: path.to_path_buf(),
        reason,
    };
    let layout = complete_layout(buf).map_err(plain)?;
    // Damage found in a complete file says whether the data-section CRC agrees.
    let note = layout.as_ref().map_or("", |l| l.crc_note.as_str());
    let bad = |reason: String| plain(format!("{reason}{note}"));
    let mut parts: BTreeMap<usize, Partial> = BTreeMap::new();
    let mut counts = ScanCounts::default();
    let mut on_message = |topic: &str, data: &[u8]| -> Result<()> {
        let parse_err = |e: serde_json::Error| bad(format!("{topic}: bad message: {e}"));
        let twice = |traj: usize, step: usize| bad(format!("trajectory {traj}: step {step} twice"));
        match topic {
            "/measured" => {
                let m: StateMsg = serde_json::from_slice(data).map_err(parse_err)?;
                let (traj, step) = (m.traj, m.step);
                if parts
                    .entry(traj)
                    .or_default()
                    .measured
                    .insert(step, m)
                    .is_some()
                {
                    return Err(twice(traj, step));
                }
            }
            "/torque" => {
                let m: TorqueMsg = serde_json::from_slice(data).map_err(parse_err)?;
                let (traj, step) = (m.traj, m.step);
                if parts
                    .entry(traj)
                    .or_default()
                    .torque
                    .insert(step, m)
                    .is_some()
                {
                    return Err(twice(traj, step));
                }
            }
            "/trajectory" => {
                let m: SummaryMsg = serde_json::from_slice(data).map_err(parse_err)?;
                let traj = m.traj;
                parts.entry(traj).or_default().summary = Some(m);
            }
            _ => {}
        }
        Ok(())
    };
    let scan_end = scan(
        buf,
        layout.as_ref(),
        &bad,
        &plain,
        &mut counts,
        &mut on_message,
    )?;
    let mut trajectories = Vec::with_capacity(parts.len());
    let mut dropped = Vec::new();
    for (index, p) in parts {
        match (p.assemble(index), &scan_end) {
            (Ok(r), _) => trajectories.push(r),
            (Err(_), ScanEnd::Truncated { .. }) => dropped.push(index),
            (Err(reason), ScanEnd::Complete) => return Err(bad(reason)),
        }
    }
    let recovery = match scan_end {
        ScanEnd::Complete => None,
        ScanEnd::Truncated { kept } => Some(Recovery {
            file_bytes: buf.len() as u64,
            kept_bytes: kept as u64,
            chunks: counts.chunks,
            messages: counts.messages,
            trajectories: trajectories.len(),
            dropped,
        }),
    };
    if trajectories.is_empty() {
        let why = match &recovery {
            Some(r) => format!("{r}: nothing usable"),
            None => "the recording holds no executed trajectory".into(),
        };
        return Err(bad(why));
    }
    Ok(Recording {
        trajectories,
        recovery,
    })
}

/// A recording as a training dataset: one trajectory per executed trajectory, labelled
/// `<label>#<execution index>` (labels repeat across iterations), with measured q, qd, qdd,
/// the applied tau and time stamps; and, for a recording cut short, what was recovered (the
/// caller should warn with it).
pub fn read_dataset(path: impl AsRef<Path>) -> Result<(TrajectoryDataset, Option<Recovery>)> {
    let rec = read_recording(path)?;
    let trajectories = rec
        .trajectories
        .into_iter()
        .map(|r| Trajectory {
            label: format!("{}#{}", r.label, r.index),
            n_dof: r.n_dof,
            t: Some(
                (0..r.q.len() / r.n_dof.max(1))
                    .map(|i| i as f64 * r.dt)
                    .collect(),
            ),
            q: r.q,
            qd: r.qd,
            qdd: r.qdd,
            tau: r.tau,
            truth: None,
        })
        .collect();
    Ok((TrajectoryDataset::new(trajectories)?, rec.recovery))
}
