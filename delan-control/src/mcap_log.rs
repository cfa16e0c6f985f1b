//! MCAP recordings of online runs: JSON-encoded channels with JSON schemas (Foxglove plots
//! them directly) and a reader that turns a recording back into a training dataset, one
//! trajectory per executed trajectory.
//!
//! Channels (one message per control step unless noted; `traj` is the execution index):
//! - `/desired`: desired q, qd, qdd;
//! - `/measured`: measured q, qd, qdd;
//! - `/torque`: applied and feed-forward torque, model version;
//! - `/tracking_error`: squared joint-position error and its running sum;
//! - `/model_swap`: one message per swap (version, trainer epoch, loss);
//! - `/trajectory`: one summary per executed trajectory (label, phase, samples, error).
//!
//! Log times are simulated time in ns, continuing across trajectories.
use crate::controller::Execution;
use crate::error::{Error, Result};
use delan_core::{Trajectory, TrajectoryDataset};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

fn vec_schema(title: &str, fields: &[&str], extra: &str) -> String {
    let props: Vec<String> = fields
        .iter()
        .map(|f| format!("\"{f}\":{{\"type\":\"array\",\"items\":{{\"type\":\"number\"}}}}"))
        .collect();
    format!(
        "{{\"title\":\"{title}\",\"type\":\"object\",\"properties\":{{\
         \"traj\":{{\"type\":\"integer\"}},\"step\":{{\"type\":\"integer\"}},\
         \"t\":{{\"type\":\"number\"}},{}{extra}}}}}",
        props.join(",")
    )
}

#[derive(Serialize, Deserialize)]
struct StateMsg {
    traj: usize,
    step: usize,
    t: f64,
    q: Vec<f64>,
    qd: Vec<f64>,
    qdd: Vec<f64>,
}

#[derive(Serialize, Deserialize)]
struct TorqueMsg {
    traj: usize,
    step: usize,
    t: f64,
    applied: Vec<f64>,
    feedforward: Vec<f64>,
    model_version: u64,
}

#[derive(Serialize, Deserialize)]
struct ErrorMsg {
    traj: usize,
    step: usize,
    t: f64,
    squared_error: Vec<f64>,
    cumulative: f64,
}

#[derive(Serialize, Deserialize)]
struct SwapMsg {
    traj: usize,
    step: usize,
    t: f64,
    version: u64,
    epoch: usize,
    loss: f64,
}

#[derive(Serialize, Deserialize)]
struct SummaryMsg {
    traj: usize,
    label: String,
    phase: String,
    iteration: usize,
    samples: usize,
    dt: f64,
    n_dof: usize,
    tracking_error: f64,
    per_joint: Vec<f64>,
    deadline_misses: usize,
}

/// Writes executed trajectories to an MCAP file.
pub struct Recorder {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    ch: [u16; 6],
    seq: u32,
    /// Simulated time at which the next execution starts, s.
    clock: f64,
}

const TOPICS: [&str; 6] = [
    "/desired",
    "/measured",
    "/torque",
    "/tracking_error",
    "/model_swap",
    "/trajectory",
];

fn mcap_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Mcap {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

impl Recorder {
    /// Creates (truncates) `path`; `metadata` (e.g. the run's configuration as JSON) is
    /// stored as an MCAP metadata record named `delan`.
    pub fn create(path: impl AsRef<Path>, metadata: &BTreeMap<String, String>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let file = File::create(&path).map_err(|source| Error::Io {
            path: path.clone(),
            source,
        })?;
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library("delan-control")
            .create(BufWriter::new(file))
            .map_err(|e| mcap_err(&path, e))?;
        let state = vec_schema("JointState", &["q", "qd", "qdd"], "");
        let torque = vec_schema(
            "Torque",
            &["applied", "feedforward"],
            ",\"model_version\":{\"type\":\"integer\"}",
        );
        let error = vec_schema(
            "TrackingError",
            &["squared_error"],
            ",\"cumulative\":{\"type\":\"number\"}",
        );
        let swap = "{\"title\":\"ModelSwap\",\"type\":\"object\",\"properties\":{\
            \"traj\":{\"type\":\"integer\"},\"step\":{\"type\":\"integer\"},\
            \"t\":{\"type\":\"number\"},\"version\":{\"type\":\"integer\"},\
            \"epoch\":{\"type\":\"integer\"},\"loss\":{\"type\":\"number\"}}}"
            .to_string();
        let summary = "{\"title\":\"TrajectorySummary\",\"type\":\"object\",\"properties\":{\
            \"traj\":{\"type\":\"integer\"},\"label\":{\"type\":\"string\"},\
            \"phase\":{\"type\":\"string\"},\"iteration\":{\"type\":\"integer\"},\
            \"samples\":{\"type\":\"integer\"},\"dt\":{\"type\":\"number\"},\
            \"n_dof\":{\"type\":\"integer\"},\"tracking_error\":{\"type\":\"number\"},\
            \"per_joint\":{\"type\":\"array\",\"items\":{\"type\":\"number\"}},\
            \"deadline_misses\":{\"type\":\"integer\"}}}"
            .to_string();
        let schemas = [
            ("delan.DesiredJointState", &state),
            ("delan.MeasuredJointState", &state),
            ("delan.Torque", &torque),
            ("delan.TrackingError", &error),
            ("delan.ModelSwap", &swap),
            ("delan.TrajectorySummary", &summary),
        ];
        let mut ch = [0u16; 6];
        for (k, (name, schema)) in schemas.iter().enumerate() {
            let sid = writer
                .add_schema(name, "jsonschema", schema.as_bytes())
                .map_err(|e| mcap_err(&path, e))?;
            ch[k] = writer
                .add_channel(sid, TOPICS[k], "json", &BTreeMap::new())
                .map_err(|e| mcap_err(&path, e))?;
        }
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "delan".into(),
                metadata: metadata.clone(),
            })
            .map_err(|e| mcap_err(&path, e))?;
        Ok(Self {
            path,
            writer,
            ch,
            seq: 0,
            clock: 0.0,
        })
    }

    fn put<T: Serialize>(&mut self, k: usize, t: f64, msg: &T) -> Result<()> {
        let data = serde_json::to_vec(msg).map_err(|e| mcap_err(&self.path, e))?;
        self.seq = self.seq.wrapping_add(1);
        let ns = ((self.clock + t) * 1e9).round().max(0.0) as u64;
        self.writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: self.ch[k],
                    sequence: self.seq,
                    log_time: ns,
                    publish_time: ns,
                },
                &data,
            )
            .map_err(|e| mcap_err(&self.path, e))
    }

    /// Writes every step of an executed trajectory and its summary.
    pub fn write_execution(&mut self, ex: &Execution) -> Result<()> {
        let n = ex.n_dof;
        let row = |v: &[f64], i: usize| v[i * n..(i + 1) * n].to_vec();
        let mut swaps = ex.swaps.iter().peekable();
        let mut cumulative = 0.0;
        for i in 0..ex.len() {
            let t = i as f64 * ex.dt;
            self.put(
                0,
                t,
                &StateMsg {
                    traj: ex.index,
                    step: i,
                    t,
                    q: row(&ex.q_des, i),
                    qd: row(&ex.qd_des, i),
                    qdd: row(&ex.qdd_des, i),
                },
            )?;
            self.put(
                1,
                t,
                &StateMsg {
                    traj: ex.index,
                    step: i,
                    t,
                    q: row(&ex.q, i),
                    qd: row(&ex.qd, i),
                    qdd: row(&ex.qdd, i),
                },
            )?;
            self.put(
                2,
                t,
                &TorqueMsg {
                    traj: ex.index,
                    step: i,
                    t,
                    applied: row(&ex.tau, i),
                    feedforward: row(&ex.tau_ff, i),
                    model_version: ex.version[i],
                },
            )?;
            let sq: Vec<f64> = (0..n)
                .map(|j| (ex.q_des[i * n + j] - ex.q[i * n + j]).powi(2))
                .collect();
            cumulative += sq.iter().sum::<f64>();
            self.put(
                3,
                t,
                &ErrorMsg {
                    traj: ex.index,
                    step: i,
                    t,
                    squared_error: sq,
                    cumulative,
                },
            )?;
            while let Some(s) = swaps.next_if(|s| s.step == i) {
                self.put(
                    4,
                    t,
                    &SwapMsg {
                        traj: ex.index,
                        step: i,
                        t,
                        version: s.version,
                        epoch: s.epoch,
                        loss: s.loss,
                    },
                )?;
            }
        }
        let (err, per_joint) = ex.tracking_error();
        let end = ex.len() as f64 * ex.dt;
        self.put(
            5,
            end,
            &SummaryMsg {
                traj: ex.index,
                label: ex.label.clone(),
                phase: ex.phase.name().into(),
                iteration: ex.iteration,
                samples: ex.len(),
                dt: ex.dt,
                n_dof: n,
                tracking_error: err,
                per_joint,
                deadline_misses: ex.deadline_misses,
            },
        )?;
        self.clock += end;
        Ok(())
    }

    /// Writes the summary section and closes the file.
    pub fn finish(mut self) -> Result<()> {
        self.writer.finish().map_err(|e| mcap_err(&self.path, e))?;
        Ok(())
    }
}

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

#[derive(Default)]
struct Partial {
    measured: Vec<Option<StateMsg>>,
    torque: Vec<Option<TorqueMsg>>,
    summary: Option<SummaryMsg>,
}

fn place<T>(v: &mut Vec<Option<T>>, step: usize, x: T) -> bool {
    if step >= 10_000_000 {
        return false;
    }
    if v.len() <= step {
        v.resize_with(step + 1, || None);
    }
    let fresh = v[step].is_none();
    v[step] = Some(x);
    fresh
}

/// Reads every executed trajectory of a recording, in execution order. A file that is not an
/// MCAP, is truncated (no footer), fails a CRC, or misses samples of a trajectory is an error.
pub fn read_recording(path: impl AsRef<Path>) -> Result<Vec<RecordedTrajectory>> {
    let path = path.as_ref();
    let buf = std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |reason: String| Error::Mcap {
        path: path.to_path_buf(),
        reason,
    };
    mcap::read::footer(&buf).map_err(|e| {
        bad(format!(
            "not a complete MCAP file ({e}); was the recording cut short?"
        ))
    })?;
    let mut parts: BTreeMap<usize, Partial> = BTreeMap::new();
    let stream = mcap::MessageStream::new(&buf).map_err(|e| bad(e.to_string()))?;
    for msg in stream {
        let msg = msg.map_err(|e| bad(format!("corrupt record: {e}")))?;
        let topic = msg.channel.topic.as_str();
        let parse_err = |e: serde_json::Error| bad(format!("{topic}: bad message: {e}"));
        match topic {
            "/measured" => {
                let m: StateMsg = serde_json::from_slice(&msg.data).map_err(parse_err)?;
                let p = parts.entry(m.traj).or_default();
                let (traj, step) = (m.traj, m.step);
                if !place(&mut p.measured, step, m) {
                    return Err(bad(format!(
                        "trajectory {traj}: step {step} twice or absurd"
                    )));
                }
            }
            "/torque" => {
                let m: TorqueMsg = serde_json::from_slice(&msg.data).map_err(parse_err)?;
                let p = parts.entry(m.traj).or_default();
                let (traj, step) = (m.traj, m.step);
                if !place(&mut p.torque, step, m) {
                    return Err(bad(format!(
                        "trajectory {traj}: step {step} twice or absurd"
                    )));
                }
            }
            "/trajectory" => {
                let m: SummaryMsg = serde_json::from_slice(&msg.data).map_err(parse_err)?;
                let traj = m.traj;
                parts.entry(traj).or_default().summary = Some(m);
            }
            _ => {}
        }
    }
    let mut out = Vec::with_capacity(parts.len());
    for (index, p) in parts {
        let s = p
            .summary
            .ok_or_else(|| bad(format!("trajectory {index} has no summary (cut short?)")))?;
        let n = s.n_dof;
        if p.measured.len() != s.samples || p.torque.len() != s.samples {
            return Err(bad(format!(
                "trajectory {index} ('{}'): {} samples announced, {} measured / {} torque \
                 messages found",
                s.label,
                s.samples,
                p.measured.len(),
                p.torque.len()
            )));
        }
        let mut r = RecordedTrajectory {
            index,
            label: s.label,
            phase: s.phase,
            iteration: s.iteration,
            n_dof: n,
            dt: s.dt,
            q: Vec::with_capacity(s.samples * n),
            qd: Vec::with_capacity(s.samples * n),
            qdd: Vec::with_capacity(s.samples * n),
            tau: Vec::with_capacity(s.samples * n),
            tau_ff: Vec::with_capacity(s.samples * n),
            tracking_error: s.tracking_error,
        };
        for (step, (m, t)) in p.measured.into_iter().zip(p.torque).enumerate() {
            let (Some(m), Some(t)) = (m, t) else {
                return Err(bad(format!("trajectory {index}: step {step} is missing")));
            };
            let lens = [m.q.len(), m.qd.len(), m.qdd.len(), t.applied.len()];
            if lens.iter().any(|l| *l != n) || t.feedforward.len() != n {
                return Err(bad(format!(
                    "trajectory {index}: step {step} does not have {n} joints"
                )));
            }
            r.q.extend(m.q);
            r.qd.extend(m.qd);
            r.qdd.extend(m.qdd);
            r.tau.extend(t.applied);
            r.tau_ff.extend(t.feedforward);
        }
        out.push(r);
    }
    if out.is_empty() {
        return Err(bad("the recording holds no executed trajectory".into()));
    }
    Ok(out)
}

/// A recording as a training dataset: one trajectory per executed trajectory, labelled
/// `<label>#<execution index>` (labels repeat across iterations), with measured q, qd, qdd,
/// the applied tau and time stamps.
pub fn read_dataset(path: impl AsRef<Path>) -> Result<TrajectoryDataset> {
    let recs = read_recording(path)?;
    let trajectories = recs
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
    Ok(TrajectoryDataset::new(trajectories)?)
}
