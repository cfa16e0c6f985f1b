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
use delan_core::io::artifact::{ArtifactLock, AtomicFile};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

// The reader moved to delan-core's dataset module (reading recordings is data I/O); these
// names stay here so code written against delan-control keeps working.
pub use delan_core::dataset::recording::{
    parse_recording, read_dataset, read_recording, RecordedTrajectory, Recording, Recovery,
    MAX_CHUNK_BYTES,
};
use delan_core::dataset::recording::{ErrorMsg, StateMsg, SummaryMsg, SwapMsg, TorqueMsg, TOPICS};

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

/// Writes executed trajectories to an MCAP file, atomically: the recording streams into a
/// temporary file beside the target (`.<stem>.tmp-<pid>-<n>.mcap`), which
/// [`Recorder::finish`] fsyncs and renames over the target; the target is locked
/// ([`ArtifactLock`]) from [`Recorder::create`] to the end. A run that fails drops the
/// temporary file; a run that is killed leaves it ([`read_recording`] recovers its complete
/// chunks) until the next recording to the same path starts, whose output check removes
/// what dead writers left ([`delan_core::io::artifact::recover`]).
pub struct Recorder {
    path: PathBuf,
    writer: mcap::Writer<AtomicFile>,
    _lock: ArtifactLock,
    ch: [u16; 6],
    seq: u32,
    /// Simulated time at which the next execution starts, s.
    clock: f64,
}

fn mcap_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Mcap {
        path: path.to_path_buf(),
        reason: e.to_string(),
    }
}

impl Recorder {
    /// Starts a recording that will replace `path` when finished; `metadata` (e.g. the run's
    /// configuration as JSON) is stored as an MCAP metadata record named `delan`. Whether an
    /// existing `path` may be replaced is the caller's decision
    /// ([`delan_core::io::preflight::check_output_target`]).
    pub fn create(path: impl AsRef<Path>, metadata: &BTreeMap<String, String>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let lock = ArtifactLock::acquire(&path)?;
        Self::create_locked(path, lock, metadata)
    }

    /// [`Recorder::create`] under `lock`, the caller's lock on `path` (taken by
    /// [`delan_core::io::preflight::lock_output_target`], which checks the path again under
    /// it).
    pub fn create_locked(
        path: impl AsRef<Path>,
        lock: ArtifactLock,
        metadata: &BTreeMap<String, String>,
    ) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let file = AtomicFile::create(&path)?;
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library("delan-control")
            .create(file)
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
            _lock: lock,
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
        let mut swaps = ex.swaps.iter().peekable();
        let mut cumulative = 0.0;
        for i in 0..ex.len() {
            let t = i as f64 * ex.dt;
            self.write_step(ex, i, t, &mut cumulative)?;
            while let Some(s) = swaps.next_if(|s| s.step == i) {
                let msg = SwapMsg {
                    traj: ex.index,
                    step: i,
                    t,
                    version: s.version,
                    epoch: s.epoch,
                    loss: s.loss,
                };
                self.put(4, t, &msg)?;
            }
        }
        let (err, per_joint) = ex.tracking_error();
        let end = ex.len() as f64 * ex.dt;
        let summary = SummaryMsg {
            traj: ex.index,
            label: ex.label.clone(),
            phase: ex.phase.name().into(),
            iteration: ex.iteration,
            samples: ex.len(),
            dt: ex.dt,
            n_dof: ex.n_dof,
            tracking_error: err,
            per_joint,
            deadline_misses: ex.deadline_misses,
        };
        self.put(5, end, &summary)?;
        self.clock += end;
        Ok(())
    }

    /// Step `i` of `ex` at time `t`: desired and measured state, torques, and the squared
    /// tracking error with its running sum `cumulative`.
    fn write_step(&mut self, ex: &Execution, i: usize, t: f64, cumulative: &mut f64) -> Result<()> {
        let n = ex.n_dof;
        let row = |v: &[f64]| v[i * n..(i + 1) * n].to_vec();
        let state = |q: &[f64], qd: &[f64], qdd: &[f64]| StateMsg {
            traj: ex.index,
            step: i,
            t,
            q: row(q),
            qd: row(qd),
            qdd: row(qdd),
        };
        self.put(0, t, &state(&ex.q_des, &ex.qd_des, &ex.qdd_des))?;
        self.put(1, t, &state(&ex.q, &ex.qd, &ex.qdd))?;
        let torque = TorqueMsg {
            traj: ex.index,
            step: i,
            t,
            applied: row(&ex.tau),
            feedforward: row(&ex.tau_ff),
            model_version: ex.version[i],
        };
        self.put(2, t, &torque)?;
        let sq: Vec<f64> = (0..n)
            .map(|j| (ex.q_des[i * n + j] - ex.q[i * n + j]).powi(2))
            .collect();
        *cumulative += sq.iter().sum::<f64>();
        let error = ErrorMsg {
            traj: ex.index,
            step: i,
            t,
            squared_error: sq,
            cumulative: *cumulative,
        };
        self.put(3, t, &error)
    }

    /// Writes the summary section, then puts the recording in place (fsync, rename).
    pub fn finish(mut self) -> Result<()> {
        self.writer.finish().map_err(|e| mcap_err(&self.path, e))?;
        self.writer.into_inner().commit()?;
        Ok(())
    }
}
