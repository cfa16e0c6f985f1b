//! `--shard i/n` and `--merge DIR...`: a profile's runs split over machines.
//!
//! Every run of an experiment goes through [`Ctx::par_map`](crate::reproduce::Ctx::par_map). Each of its items has a
//! stable key, (experiment, call number within the experiment, item index), and a global
//! index `g = base(experiment) + items of the experiment's earlier calls + item index`,
//! where `base` is a hash of the experiment's name (so the numbering does not depend on
//! `--only` or on which experiments another shard could finish). Shard i of n computes the
//! items with `g mod n = i - 1` (strided, so every configuration is spread over the
//! shards) and stores each result as JSON under `<out>/runs/<experiment>/`; an experiment
//! whose aggregation needs items the shard does not have stops there. `--merge` reads the
//! shards' `runs/` and runs every experiment with each item taken from them, so the
//! aggregation, figures and claims are the same code as an unsharded run's; the items of an
//! experiment's later stages, which no shard could reach (each stops at the first call it
//! cannot complete alone), are computed by the merge itself. Floats
//! round-trip exactly: serde_json writes the shortest representation that parses back to
//! the same bits, and its `float_roundtrip` feature (enabled in the workspace) parses it
//! back exactly.
use anyhow::{bail, Context, Result};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Mutex;

/// `--shard i/n`: the i-th (1-based) of n disjoint slices of the runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ShardSpec {
    /// 1..=count.
    pub index: usize,
    pub count: usize,
}

impl FromStr for ShardSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("'{s}' is not a shard i/n with 1 <= i <= n (e.g. 2/3)");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count): (usize, usize) = (
            i.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if count == 0 || index == 0 || index > count {
            return Err(bad());
        }
        Ok(Self { index, count })
    }
}

impl ShardSpec {
    /// Whether the item of global index `g` belongs to this shard.
    pub fn owns(&self, g: u64) -> bool {
        g % self.count as u64 == (self.index - 1) as u64
    }
}

/// What an invocation does with the items of `par_map`.
#[derive(Clone, Debug)]
pub enum Mode {
    /// Compute every item; nothing is cached.
    Whole,
    /// Compute this shard's items, store them, and stop experiments that need others.
    Shard(ShardSpec),
    /// Take every item from the shards' stores (`runs/` relative key -> file).
    Merge(BTreeMap<String, PathBuf>),
}

/// One stored item: its key, what it was computed for, and its result.
#[derive(Debug, Serialize, Deserialize)]
pub struct Stored<R> {
    pub experiment: String,
    pub call: usize,
    pub index: usize,
    /// The item's `Debug` text: a stored result is only used for the same item.
    pub item: String,
    /// SHA-256 of the profile's text and the seed count it ran with.
    pub profile_sha256: String,
    pub seeds: usize,
    /// Wall time of computing the item, s.
    pub seconds: f64,
    pub result: R,
}

/// The header of a stored item, read without its result.
#[derive(Debug, Deserialize)]
struct Header {
    item: String,
    profile_sha256: String,
    seeds: usize,
    seconds: f64,
}

/// Called by a computation with (position in its items, result, seconds) as each one
/// finishes ([`Runs::map`]).
pub type Done<'a, R> = &'a (dyn Fn(usize, &R, f64) -> Result<()> + Sync);

/// What identifies the runs an item belongs to.
#[derive(Clone, Debug)]
pub struct Identity {
    pub profile_sha256: String,
    pub seeds: usize,
}

/// The position of the running experiment's next `par_map` call.
#[derive(Debug, Default)]
struct Cursor {
    experiment: String,
    call: usize,
    /// Items of the experiment's earlier calls.
    offset: usize,
    /// Set when a shard stopped the experiment for want of other shards' items.
    incomplete: Option<String>,
    /// Items computed / taken from a store, and the stored items' seconds, this experiment.
    computed: usize,
    loaded: usize,
    item_seconds: f64,
}

/// The item store and the cursor of the running experiment.
#[derive(Debug)]
pub struct Runs {
    pub mode: Mode,
    /// `<out>/runs`.
    dir: PathBuf,
    identity: Identity,
    cursor: Mutex<Cursor>,
}

/// The store's file of an item, relative to `runs/`.
pub fn key(experiment: &str, call: usize, index: usize) -> String {
    format!("{experiment}/{call:03}-{index:06}.json")
}

/// 64-bit FNV-1a of the experiment's name: where its items start in the global numbering.
pub fn base(experiment: &str) -> u64 {
    experiment.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Per experiment: (items computed, items taken from a store, the items' seconds).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Tally {
    pub computed: usize,
    pub loaded: usize,
    pub item_seconds: f64,
}

impl Runs {
    pub fn new(mode: Mode, out: &Path, identity: Identity) -> Self {
        Self {
            mode,
            dir: out.join("runs"),
            identity,
            cursor: Mutex::new(Cursor::default()),
        }
    }

    /// Starts counting the calls of `experiment` from 0.
    pub fn begin(&self, experiment: &str) {
        *self.cursor.lock().expect("cursor") = Cursor {
            experiment: experiment.into(),
            ..Cursor::default()
        };
    }

    /// Why the running experiment stopped in this shard, if it did; and its tally.
    pub fn end(&self) -> (Option<String>, Tally) {
        let mut c = self.cursor.lock().expect("cursor");
        (
            c.incomplete.take(),
            Tally {
                computed: c.computed,
                loaded: c.loaded,
                item_seconds: c.item_seconds,
            },
        )
    }

    /// Gathers the items stored under each `DIR/runs/` of `dirs`; an item stored twice must
    /// have the same result.
    pub fn gather(dirs: &[PathBuf]) -> Result<BTreeMap<String, PathBuf>> {
        let mut found: BTreeMap<String, PathBuf> = BTreeMap::new();
        for d in dirs {
            let runs = d.join("runs");
            // A shard whose slice held no run of the selected experiments wrote its
            // manifest (checked before this) but no runs directory: it adds nothing.
            if !runs.exists() && d.join(MANIFEST_FILE).is_file() {
                continue;
            }
            let experiments = std::fs::read_dir(&runs).with_context(|| {
                format!(
                    "--merge: reading {} (a directory a `--shard i/n` run wrote)",
                    runs.display()
                )
            })?;
            for e in experiments {
                let e = e.with_context(|| format!("reading {}", runs.display()))?;
                if !e.path().is_dir() {
                    continue;
                }
                let name = e.file_name().to_string_lossy().to_string();
                for f in std::fs::read_dir(e.path())
                    .with_context(|| format!("reading {}", e.path().display()))?
                {
                    let path = f?.path();
                    // A hidden name is a writer's temporary, never a stored run.
                    let hidden = path
                        .file_name()
                        .is_some_and(|n| n.to_string_lossy().starts_with('.'));
                    if hidden || path.extension().is_none_or(|x| x != "json") {
                        continue;
                    }
                    let file = path.file_name().expect("a file").to_string_lossy();
                    let k = format!("{name}/{file}");
                    match found.get(&k) {
                        Some(prev) if !same_result(prev, &path)? => bail!(
                            "--merge: {} and {} hold different results for the same run",
                            prev.display(),
                            path.display()
                        ),
                        Some(_) => {}
                        None => {
                            found.insert(k, path);
                        }
                    }
                }
            }
        }
        if found.is_empty() {
            bail!(
                "--merge: no stored runs under {}",
                dirs.iter()
                    .map(|d| d.join("runs").display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        Ok(found)
    }

    /// The items of the running experiment's next call: computed by `compute`, or taken
    /// from the store, as the mode says (see the module's doc). `compute` gets the items to
    /// compute and a [`Done`] to call with each result as it finishes: a shard stores it
    /// there, so a run stopped mid-call keeps what it finished and its rerun resumes.
    pub fn map<T, R, F>(&self, items: &[T], compute: F) -> Result<Vec<R>>
    where
        T: Sync + Debug,
        R: Send + Serialize + DeserializeOwned,
        F: Fn(&[&T], Done<'_, R>) -> Result<Vec<(R, f64)>>,
    {
        let nothing = |_: usize, _: &R, _: f64| -> Result<()> { Ok(()) };
        let (experiment, call, offset) = {
            let mut c = self.cursor.lock().expect("cursor");
            let at = (c.experiment.clone(), c.call, c.offset);
            c.call += 1;
            c.offset += items.len();
            at
        };
        let g0 = base(&experiment).wrapping_add(offset as u64);
        let g = |i: usize| g0.wrapping_add(i as u64);
        match &self.mode {
            Mode::Whole => {
                let all: Vec<&T> = items.iter().collect();
                let out = compute(&all, &nothing)?;
                let mut c = self.cursor.lock().expect("cursor");
                c.computed += out.len();
                c.item_seconds += out.iter().map(|(_, s)| s).sum::<f64>();
                Ok(out.into_iter().map(|(r, _)| r).collect())
            }
            Mode::Merge(found) => {
                let mut out: Vec<Option<R>> = Vec::with_capacity(items.len());
                let mut missing = Vec::new();
                let mut seconds = 0.0;
                let mut loaded = 0;
                for (i, it) in items.iter().enumerate() {
                    let k = key(&experiment, call, i);
                    match found.get(&k) {
                        Some(path) => {
                            let (r, s) = self.load(path, it)?;
                            seconds += s;
                            loaded += 1;
                            out.push(Some(r));
                        }
                        None => {
                            missing.push((k, g(i), i));
                            out.push(None);
                        }
                    }
                }
                // Every shard computes its share of an experiment's first call, so a run
                // missing there is a missing or failed shard. A later call (a stage that
                // needs the first one's results) no shard could finish: each stopped at
                // the first call it could not complete alone. Its runs are computed here,
                // by the same code, so the merge still equals the unsharded run.
                if !missing.is_empty() && call > 0 {
                    let todo: Vec<&T> = missing.iter().map(|(_, _, i)| &items[*i]).collect();
                    let computed = compute(&todo, &nothing)?;
                    let mut c = self.cursor.lock().expect("cursor");
                    c.computed += computed.len();
                    for ((_, _, i), (r, s)) in missing.iter().zip(computed) {
                        c.item_seconds += s;
                        out[*i] = Some(r);
                    }
                    missing.clear();
                }
                if !missing.is_empty() {
                    let list = missing
                        .iter()
                        .take(5)
                        .map(|(k, g, _)| format!("runs/{k} (global index {g})"))
                        .collect::<Vec<_>>()
                        .join(", ");
                    bail!(
                        "--merge: {} of {} runs of {experiment} are in none of the shards' \
                         directories, e.g. {list}; is a shard missing, or did it fail?",
                        missing.len(),
                        items.len()
                    );
                }
                let mut c = self.cursor.lock().expect("cursor");
                c.loaded += loaded;
                c.item_seconds += seconds;
                Ok(out
                    .into_iter()
                    .map(|r| r.expect("every run found or computed"))
                    .collect())
            }
            Mode::Shard(spec) => {
                // This shard's items not yet stored (a rerun after preemption keeps what
                // is), then every item this directory holds.
                let mut slots: Vec<Option<(R, f64)>> = Vec::with_capacity(items.len());
                let mut todo = Vec::new();
                let mut loaded = 0;
                for (i, it) in items.iter().enumerate() {
                    let path = self.dir.join(key(&experiment, call, i));
                    if path.is_file() {
                        slots.push(Some(self.load(&path, it)?));
                        loaded += 1;
                    } else {
                        if spec.owns(g(i)) {
                            todo.push(i);
                        }
                        slots.push(None);
                    }
                }
                let mine: Vec<&T> = todo.iter().map(|&i| &items[i]).collect();
                // Each result is stored as it finishes (the j-th of `mine` is item todo[j]).
                let store = |j: usize, r: &R, s: f64| {
                    self.store(&experiment, call, todo[j], &items[todo[j]], r, s)
                };
                let computed = if mine.is_empty() {
                    Vec::new()
                } else {
                    compute(&mine, &store)?
                };
                for (&i, rs) in todo.iter().zip(computed) {
                    slots[i] = Some(rs);
                }
                let have = slots.iter().filter(|s| s.is_some()).count();
                let mut c = self.cursor.lock().expect("cursor");
                c.computed += todo.len();
                c.loaded += loaded;
                c.item_seconds += slots.iter().flatten().map(|(_, s)| s).sum::<f64>();
                if have < items.len() {
                    let why = format!(
                        "shard {}/{} holds {have} of the {} runs of call {call}; the others \
                         are other shards' (merge them with --merge)",
                        spec.index,
                        spec.count,
                        items.len()
                    );
                    c.incomplete = Some(why.clone());
                    bail!(why);
                }
                Ok(slots.into_iter().map(|s| s.expect("all held").0).collect())
            }
        }
    }

    /// A stored item's result, checked to be for `item` under this profile and seed count.
    fn load<T: Debug, R: DeserializeOwned>(&self, path: &Path, item: &T) -> Result<(R, f64)> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the stored run {}", path.display()))?;
        let h: Header = serde_json::from_str(&text)
            .with_context(|| format!("parsing the stored run {}", path.display()))?;
        let want = format!("{item:?}");
        if h.item != want
            || h.profile_sha256 != self.identity.profile_sha256
            || h.seeds != self.identity.seeds
        {
            bail!(
                "the stored run {} is of another set-up: item {}, profile SHA-256 {}, {} seeds; \
                 this run's item is {want}, profile {}, {} seeds (remove the stale runs/ \
                 directory, or merge shards of one profile only)",
                path.display(),
                h.item,
                h.profile_sha256,
                h.seeds,
                self.identity.profile_sha256,
                self.identity.seeds
            );
        }
        let s: Stored<R> = serde_json::from_str(&text)
            .with_context(|| format!("parsing the stored run {}", path.display()))?;
        Ok((s.result, h.seconds))
    }

    fn store<T: Debug, R: Serialize>(
        &self,
        experiment: &str,
        call: usize,
        index: usize,
        item: &T,
        result: &R,
        seconds: f64,
    ) -> Result<()> {
        let path = self.dir.join(key(experiment, call, index));
        let parent = path.parent().expect("runs/<experiment>");
        std::fs::create_dir_all(parent)
            .with_context(|| format!("creating {}", parent.display()))?;
        let s = Stored {
            experiment: experiment.into(),
            call,
            index,
            item: format!("{item:?}"),
            profile_sha256: self.identity.profile_sha256.clone(),
            seeds: self.identity.seeds,
            seconds,
            result,
        };
        // Written whole, then renamed (the one atomic writer): a shard killed mid-write
        // leaves no half file that a rerun would take for a result.
        super::write_atomic(&path, serde_json::to_string(&s)?.as_bytes())
    }
}

/// Whether two stored items hold the same result (their timing aside).
fn same_result(a: &Path, b: &Path) -> Result<bool> {
    let read = |p: &Path| -> Result<serde_json::Value> {
        let t = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        let v: serde_json::Value =
            serde_json::from_str(&t).with_context(|| format!("parsing {}", p.display()))?;
        Ok(v.get("result").cloned().unwrap_or_default())
    };
    Ok(read(a)? == read(b)?)
}

/// `<out>/shard.json`: which slice a directory holds, for `--merge` to check the set.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Manifest {
    pub index: usize,
    pub count: usize,
    pub profile: String,
    pub profile_sha256: String,
    pub seeds: usize,
    pub wall_seconds: f64,
    /// Per experiment: runs computed here and runs found stored.
    pub experiments: BTreeMap<String, (usize, usize)>,
}

/// Checks that the shard directories are one complete set of slices of one profile: the
/// same n, profile hash and seeds, and every index 1..=n once.
pub fn check_manifests(dirs: &[PathBuf], identity: &Identity) -> Result<Vec<Manifest>> {
    let mut ms = Vec::new();
    for d in dirs {
        let p = d.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&p).with_context(|| {
            format!(
                "--merge: reading {} (written by `--shard i/n`)",
                p.display()
            )
        })?;
        let m: Manifest =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?;
        if m.profile_sha256 != identity.profile_sha256 || m.seeds != identity.seeds {
            bail!(
                "--merge: {} ran profile `{}` (SHA-256 {}, {} seeds), not this merge's \
                 (SHA-256 {}, {} seeds)",
                d.display(),
                m.profile,
                m.profile_sha256,
                m.seeds,
                identity.profile_sha256,
                identity.seeds
            );
        }
        ms.push(m);
    }
    let n = ms[0].count;
    if let Some(m) = ms.iter().find(|m| m.count != n) {
        bail!(
            "--merge: the directories are slices of different splits ({}/{} and ?/{n})",
            m.index,
            m.count
        );
    }
    let mut seen = vec![0usize; n];
    for m in &ms {
        seen[m.index - 1] += 1;
    }
    let missing: Vec<String> = (1..=n)
        .filter(|i| seen[i - 1] == 0)
        .map(|i| format!("{i}/{n}"))
        .collect();
    if !missing.is_empty() {
        bail!("--merge: shard {} is missing", missing.join(", "));
    }
    Ok(ms)
}

/// The manifest a `--shard i/n` run writes in its `--out`.
pub const MANIFEST_FILE: &str = "shard.json";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shard_without_runs_adds_nothing_to_a_merge() {
        let (a, b) = (tmp("runs-a"), tmp("runs-none"));
        std::fs::create_dir_all(a.join("runs/seeding")).unwrap();
        std::fs::write(a.join("runs/seeding/r1.json"), "{}").unwrap();
        std::fs::create_dir_all(&b).unwrap();
        // Without a manifest a directory is no shard: reading its runs fails, naming it.
        let e = format!("{:#}", Runs::gather(&[a.clone(), b.clone()]).unwrap_err());
        assert!(e.contains("runs-none"), "{e}");
        std::fs::write(b.join(MANIFEST_FILE), "{}").unwrap();
        let found = Runs::gather(&[a.clone(), b.clone()]).unwrap();
        assert_eq!(found.keys().collect::<Vec<_>>(), ["seeding/r1.json"]);
        for d in [a, b] {
            std::fs::remove_dir_all(d).unwrap();
        }
    }

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("delan-shard-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn id() -> Identity {
        Identity {
            profile_sha256: "abc".into(),
            seeds: 3,
        }
    }

    #[test]
    fn shard_specs_parse_and_reject() {
        assert_eq!(
            "2/3".parse::<ShardSpec>(),
            Ok(ShardSpec { index: 2, count: 3 })
        );
        for bad in ["0/3", "4/3", "1/0", "3", "a/b", "1/3/4", ""] {
            let e = bad.parse::<ShardSpec>().unwrap_err();
            assert!(e.contains(&format!("'{bad}'")), "{e}");
        }
    }

    #[test]
    fn the_shards_partition_the_items() {
        let specs: Vec<ShardSpec> = (1..=3).map(|index| ShardSpec { index, count: 3 }).collect();
        for g in 0..100u64 {
            assert_eq!(specs.iter().filter(|s| s.owns(g)).count(), 1, "{g}");
        }
        // FNV-1a's published test vectors: "" and "a".
        assert_eq!(base(""), 0xcbf29ce484222325);
        assert_eq!(base("a"), 0xaf63dc4c8601ec8c);
    }

    /// Items squared, with the items each computation saw.
    #[allow(clippy::type_complexity)]
    fn square(
        seen: &Mutex<Vec<u64>>,
    ) -> impl Fn(&[&u64], Done<'_, f64>) -> Result<Vec<(f64, f64)>> + '_ {
        move |xs: &[&u64], done: Done<'_, f64>| {
            seen.lock().unwrap().extend(xs.iter().copied());
            xs.iter()
                .enumerate()
                .map(|(j, &&x)| {
                    let r = (x as f64).sqrt() / 3.0;
                    done(j, &r, 0.5)?;
                    Ok((r, 0.5))
                })
                .collect()
        }
    }

    /// A shard stopped in the middle of a call (here: its computation fails after two
    /// results) keeps the results it finished; its rerun computes only the others, and
    /// the whole gives what an uninterrupted shard gives.
    #[test]
    fn a_shard_stopped_mid_call_keeps_what_it_finished() {
        let items: Vec<u64> = (0..9).collect();
        let spec = ShardSpec { index: 1, count: 1 };
        let dir = tmp("mid");
        let runs = Runs::new(Mode::Shard(spec), &dir, id());
        runs.begin("exp");
        let e = runs
            .map(&items, |xs: &[&u64], done: Done<'_, f64>| {
                for (j, &&x) in xs.iter().enumerate().take(2) {
                    done(j, &(x as f64 * 2.0), 0.25)?;
                }
                anyhow::bail!("preempted")
            })
            .unwrap_err();
        assert!(e.to_string().contains("preempted"), "{e}");
        let _ = runs.end();
        runs.begin("exp");
        let seen: Mutex<Vec<u64>> = Mutex::new(vec![]);
        let got = runs
            .map(&items, |xs: &[&u64], done: Done<'_, f64>| {
                seen.lock().unwrap().extend(xs.iter().copied());
                xs.iter()
                    .enumerate()
                    .map(|(j, &&x)| {
                        done(j, &(x as f64 * 2.0), 0.25)?;
                        Ok((x as f64 * 2.0, 0.25))
                    })
                    .collect()
            })
            .unwrap();
        assert_eq!(*seen.lock().unwrap(), (2..9).collect::<Vec<u64>>());
        assert_eq!(
            got,
            items.iter().map(|&x| x as f64 * 2.0).collect::<Vec<_>>()
        );
    }

    #[test]
    fn shards_store_their_items_and_a_merge_takes_every_one_bit_for_bit() {
        let items: Vec<u64> = (0..10).collect();
        let whole = Runs::new(Mode::Whole, &tmp("unused"), id());
        whole.begin("exp");
        let seen = Mutex::new(vec![]);
        let want = whole.map(&items, square(&seen)).unwrap();
        let dirs: Vec<PathBuf> = (1..=3).map(|i| tmp(&format!("s{i}"))).collect();
        let mut computed = vec![];
        for (i, d) in dirs.iter().enumerate() {
            let spec = ShardSpec {
                index: i + 1,
                count: 3,
            };
            let runs = Runs::new(Mode::Shard(spec), d, id());
            runs.begin("exp");
            let seen = Mutex::new(vec![]);
            let e = runs.map(&items, square(&seen)).unwrap_err();
            assert!(
                e.to_string().contains(&format!("shard {}/3 holds", i + 1)),
                "{e}"
            );
            let (why, tally) = runs.end();
            assert!(why.is_some());
            assert_eq!(tally.computed, seen.lock().unwrap().len());
            computed.extend(seen.into_inner().unwrap());
            // A rerun of the shard computes nothing again.
            runs.begin("exp");
            let again = Mutex::new(vec![]);
            assert!(runs.map(&items, square(&again)).is_err());
            assert!(again.lock().unwrap().is_empty());
        }
        computed.sort();
        assert_eq!(computed, items, "every item computed by exactly one shard");
        let merged = Runs::new(Mode::Merge(Runs::gather(&dirs).unwrap()), &tmp("m"), id());
        merged.begin("exp");
        let got: Vec<f64> = merged
            .map(
                &items,
                |_: &[&u64], _: Done<'_, f64>| -> Result<Vec<(f64, f64)>> {
                    panic!("a merge computes nothing")
                },
            )
            .unwrap();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&got), bits(&want));
        assert_eq!(merged.end().1.item_seconds, 5.0);
        // Without shard 2 the merge names a missing run.
        let partial = Runs::gather(&[dirs[0].clone(), dirs[2].clone()]).unwrap();
        let merged = Runs::new(Mode::Merge(partial), &tmp("m"), id());
        merged.begin("exp");
        let e = merged
            .map(
                &items,
                |_: &[&u64], _: Done<'_, f64>| -> Result<Vec<(f64, f64)>> { unreachable!() },
            )
            .unwrap_err()
            .to_string();
        assert!(e.contains("runs of exp are in none of the shards"), "{e}");
        // Items of another profile are refused, naming the file.
        let other = Runs::new(
            Mode::Merge(Runs::gather(&dirs).unwrap()),
            &tmp("m"),
            Identity {
                profile_sha256: "def".into(),
                seeds: 3,
            },
        );
        other.begin("exp");
        let e = other
            .map(
                &items,
                |_: &[&u64], _: Done<'_, f64>| -> Result<Vec<(f64, f64)>> { unreachable!() },
            )
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("is of another set-up") && e.contains("000-0000"),
            "{e}"
        );
        // So are items whose list changed.
        let merged = Runs::new(Mode::Merge(Runs::gather(&dirs).unwrap()), &tmp("m"), id());
        merged.begin("exp");
        let shifted: Vec<u64> = (1..11).collect();
        let e = merged
            .map(
                &shifted,
                |_: &[&u64], _: Done<'_, f64>| -> Result<Vec<(f64, f64)>> { unreachable!() },
            )
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("item 0") && e.contains("this run's item is 1"),
            "{e}"
        );
        for d in &dirs {
            std::fs::remove_dir_all(d).unwrap();
        }
    }

    #[test]
    fn floats_round_trip_bit_for_bit() {
        // Values whose shortest decimal form parses 1 ulp off without serde_json's
        // float_roundtrip feature, and extremes.
        let v = [
            0.1 + 0.2,
            2.0f64.sqrt() / 3.0,
            1.0 / 3.0,
            5e-324,
            f64::MAX,
            -2.2250738585072014e-308,
            0.30000000000000004,
            1.7976931348623157e308 / 7.0,
        ];
        let mut rng: u64 = 0x9e3779b97f4a7c15;
        let mut all: Vec<f64> = v.to_vec();
        for _ in 0..10_000 {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            let x = f64::from_bits(rng);
            if x.is_finite() {
                all.push(x);
            }
        }
        let text = serde_json::to_string(&all).unwrap();
        let back: Vec<f64> = serde_json::from_str(&text).unwrap();
        for (a, b) in all.iter().zip(&back) {
            assert_eq!(a.to_bits(), b.to_bits(), "{a:e}");
        }
    }

    #[test]
    fn manifests_must_form_one_complete_split() {
        let dirs: Vec<PathBuf> = (1..=3).map(|i| tmp(&format!("man{i}"))).collect();
        let write = |d: &Path, index: usize, count: usize, sha: &str| {
            std::fs::create_dir_all(d).unwrap();
            let m = Manifest {
                index,
                count,
                profile: "test".into(),
                profile_sha256: sha.into(),
                seeds: 3,
                wall_seconds: 1.0,
                experiments: BTreeMap::new(),
            };
            std::fs::write(d.join("shard.json"), serde_json::to_string(&m).unwrap()).unwrap();
        };
        for (i, d) in dirs.iter().enumerate() {
            write(d, i + 1, 3, "abc");
        }
        assert_eq!(check_manifests(&dirs, &id()).unwrap().len(), 3);
        let e = check_manifests(&dirs[..2], &id()).unwrap_err().to_string();
        assert!(e.contains("shard 3/3 is missing"), "{e}");
        write(&dirs[2], 2, 3, "abc");
        let e = check_manifests(&dirs, &id()).unwrap_err().to_string();
        assert!(e.contains("shard 3/3 is missing"), "{e}");
        write(&dirs[2], 3, 4, "abc");
        assert!(check_manifests(&dirs, &id())
            .unwrap_err()
            .to_string()
            .contains("different splits"));
        write(&dirs[2], 3, 3, "zzz");
        assert!(check_manifests(&dirs, &id())
            .unwrap_err()
            .to_string()
            .contains("not this merge's"));
        for d in &dirs {
            std::fs::remove_dir_all(d).unwrap();
        }
    }
}
