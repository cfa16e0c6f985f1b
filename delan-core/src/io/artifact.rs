//! Atomic, locked output artifacts: a checkpoint directory or a recording either is the
//! complete old one or the complete new one, whatever happens while it is written (SIGKILL,
//! full disk, power loss after the final fsync), and two writers never interleave.
//!
//! - [`ArtifactLock`]: an exclusive advisory lock (`flock`) on `<parent>/.<name>.lock`
//!   that records its holder; a second writer gets [`Error::Locked`] naming it. The kernel
//!   drops the lock when its process dies, so a stale lock file never blocks.
//! - [`StagedDir`]: a directory written beside its target and swapped in by one rename.
//! - [`AtomicFile`] / [`write_file_atomic`]: the same for a single file.
//! - [`recover`] / [`sweep_dir`]: what dead writers left beside a target, cleaned up.
//!
//! The checks a command runs on its output paths before any work (and the lock taken
//! between them) are [`super::preflight`]'s, which builds on this file.
//!
//! The protocol (see [`StagedDir::commit`]): every file is written and fsynced inside a
//! staging directory `<parent>/.<name>.tmp-<pid>-<n>` on the target's filesystem, the staging
//! directory is fsynced, then it replaces the target in one `renameat2(RENAME_EXCHANGE)` (or
//! `rename` when there is no target yet), the parent directory is fsynced, and the old
//! directory, now at the staging path, is removed. Each step leaves either the old or the new
//! artifact at the target path.
use crate::error::{Error, Result};
use std::ffi::OsString;
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

pub(super) fn io_err(path: &Path, source: io::Error) -> Error {
    Error::Io {
        path: path.to_path_buf(),
        source,
    }
}

pub(super) fn target_err(path: &Path, reason: impl Into<String>) -> Error {
    Error::Target {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

pub(super) fn input_err(path: &Path, reason: impl Into<String>) -> Error {
    Error::Input {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// The directory that holds `path` (`.` for a bare name).
pub(super) fn parent_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// The last component of `path`, or an error for paths like `/` or `..` that name none.
pub(super) fn name_of(path: &Path) -> Result<OsString> {
    path.file_name()
        .map(|n| n.to_os_string())
        .ok_or_else(|| target_err(path, "names no file or directory (no last component)"))
}

/// `<parent>/.<name><suffix>`: a hidden sibling of `path`, on the same filesystem.
pub(super) fn sibling(path: &Path, suffix: &str) -> Result<PathBuf> {
    let mut n = OsString::from(".");
    n.push(name_of(path)?);
    n.push(suffix);
    Ok(parent_of(path).join(n))
}

/// A suffix no other staging path of this process or any live process uses.
pub(super) fn unique_suffix(kind: &str) -> String {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.subsec_nanos());
    format!(
        ".{kind}-{}-{}{nanos:09}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

/// fsync of a directory, so the renames and creations inside it are durable.
fn sync_dir(dir: &Path) -> Result<()> {
    File::open(dir)
        .and_then(|f| f.sync_all())
        .map_err(|e| io_err(dir, e))
}

/// `2026-12-15 01:06:18 UTC` for a Unix time in seconds (proleptic Gregorian calendar).
fn utc(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // Days to civil date (H. Hinnant's algorithm), valid for every u64 second count here.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02} {:02}:{:02}:{:02} UTC",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// An exclusive advisory lock on an output artifact, held until dropped.
///
/// The lock is `flock(LOCK_EX | LOCK_NB)` on `<parent>/.<name>.lock`, which holds the
/// holder's pid, start time and command line. The kernel releases a flock when the last
/// descriptor closes, so the lock of a killed process is free at once; its leftover file is
/// reused. On drop the file is unlinked while still locked, and [`ArtifactLock::acquire`]
/// re-checks after locking that the path still names the file it locked, so two processes
/// can never both believe they hold it.
#[derive(Debug)]
pub struct ArtifactLock {
    file: File,
    path: PathBuf,
}

impl ArtifactLock {
    /// Locks `target` (which need not exist) for this process, or fails at once with
    /// [`Error::Locked`] naming the current holder.
    pub fn acquire(target: &Path) -> Result<Self> {
        let path = sibling(target, ".lock")?;
        for _ in 0..16 {
            let file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .map_err(|e| lock_open_err(target, &path, e))?;
            if let Err(e) = flock_exclusive(&file) {
                if e.kind() == io::ErrorKind::WouldBlock {
                    return Err(Error::Locked {
                        path: target.to_path_buf(),
                        holder: describe_holder(&file, &path),
                    });
                }
                return Err(io_err(&path, e));
            }
            // A previous holder may have unlinked the file between our open and our lock:
            // the lock then protects nothing, so start again on the current file.
            if same_file(&file, &path) {
                let mut lock = Self { file, path };
                lock.record_holder().map_err(|e| io_err(&lock.path, e))?;
                return Ok(lock);
            }
        }
        Err(target_err(
            target,
            format!("lock file {} keeps being replaced", path.display()),
        ))
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn record_holder(&mut self) -> io::Result<()> {
        let started = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        let command: Vec<String> = std::env::args().collect();
        self.file.set_len(0)?;
        self.file.seek(SeekFrom::Start(0))?;
        write!(
            self.file,
            "pid {}\nstarted {} (unix {started})\ncommand {}\n",
            std::process::id(),
            utc(started),
            command.join(" ")
        )?;
        self.file.flush()
    }
}

impl Drop for ArtifactLock {
    fn drop(&mut self) {
        // Unlink while still holding the lock (see acquire); the lock goes with the file.
        let _ = fs::remove_file(&self.path);
    }
}

/// Why the lock file of `target` could not be opened, in terms of `target`: a missing or
/// non-directory parent is the user's `--out` at fault, not the hidden lock file.
fn lock_open_err(target: &Path, lock: &Path, e: io::Error) -> Error {
    let parent = parent_of(target);
    match fs::metadata(&parent) {
        Err(pe) if pe.kind() == io::ErrorKind::NotFound => target_err(
            target,
            format!("its parent directory {} does not exist", parent.display()),
        ),
        Ok(m) if !m.is_dir() => target_err(
            target,
            format!("its parent {} is not a directory", parent.display()),
        ),
        Err(pe) => describe_path_error(&parent, pe),
        Ok(_) => io_err(lock, e),
    }
}

#[cfg(unix)]
fn flock_exclusive(file: &File) -> io::Result<()> {
    use std::os::fd::AsRawFd;
    // SAFETY: flock on a descriptor this function borrows; no memory is passed.
    let r = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if r == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

#[cfg(not(unix))]
fn flock_exclusive(_file: &File) -> io::Result<()> {
    Ok(())
}

#[cfg(unix)]
fn same_file(file: &File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn same_file(_file: &File, path: &Path) -> bool {
    path.exists()
}

/// What the lock file says about its holder, on one line.
fn describe_holder(file: &File, path: &Path) -> String {
    let mut text = String::new();
    let _ = file.take(4096).read_to_string(&mut text);
    let field = |key: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(key))
            .map(|v| v.trim().to_string())
    };
    match field("pid ") {
        Some(pid) => format!(
            "pid {pid} ({}) since {} (lock file {})",
            field("command ").unwrap_or_default(),
            field("started ").unwrap_or_else(|| "?".into()),
            path.display()
        ),
        None => format!(
            "another process that has not recorded itself yet (lock file {})",
            path.display()
        ),
    }
}

/// Whether process `pid` is alive (or exists under another user).
#[cfg(unix)]
fn alive(pid: u32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return false;
    };
    // SAFETY: kill with signal 0 only checks for existence.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH)
}

#[cfg(not(unix))]
fn alive(_pid: u32) -> bool {
    true
}

/// What a leftover entry of this module's protocol is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Leftover {
    /// A staging directory, a temporary file or a probe: debris once its writer is dead.
    Temp,
    /// An old directory set aside by the fallback of [`StagedDir::commit`]: the target
    /// itself if the writer died between its two renames.
    Old,
}

/// Parses a directory entry's name as one of the names this module's writers use beside
/// a target, giving (the target's file name, the writer's pid, what it is):
/// `.<name>.tmp-<pid>-<n>` ([`StagedDir`], [`AtomicFile`] without an extension),
/// `.<stem>.tmp-<pid>-<n>.<ext>` ([`AtomicFile`], extension kept), `.<name>.old-<pid>-<n>`,
/// `.<name>.probe-<pid>-<n>` (the probe of
/// [`check_output_target`](super::preflight::check_output_target)) and `<name>.npz.tmp<pid>`
/// (what `write_npz` wrote before it used [`AtomicFile`]). Anything else is not ours: `None`.
fn parse_leftover(file_name: &str) -> Option<(String, u32, Leftover)> {
    if let Some(hidden) = file_name.strip_prefix('.') {
        for (marker, kind) in [
            (".tmp-", Leftover::Temp),
            (".old-", Leftover::Old),
            (".probe-", Leftover::Temp),
        ] {
            let Some(at) = hidden.rfind(marker) else {
                continue;
            };
            let (name, rest) = (&hidden[..at], &hidden[at + marker.len()..]);
            let (pid, rest) = rest.split_once('-')?;
            let pid: u32 = pid.parse().ok()?;
            let (counter, ext) = match rest.split_once('.') {
                Some((c, e)) if !e.is_empty() => (c, Some(e)),
                Some(_) => return None,
                None => (rest, None),
            };
            if name.is_empty() || counter.is_empty() || !counter.bytes().all(|b| b.is_ascii_digit())
            {
                return None;
            }
            let target = match ext {
                Some(ext) => format!("{name}.{ext}"),
                None => name.to_string(),
            };
            return Some((target, pid, kind));
        }
        return None;
    }
    let at = file_name.rfind(".npz.tmp")?;
    let pid = &file_name[at + ".npz.tmp".len()..];
    if pid.is_empty() || !pid.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    Some((
        file_name[..at + ".npz".len()].to_string(),
        pid.parse().ok()?,
        Leftover::Temp,
    ))
}

/// Cleans up after writers of `target` that died: their staging directories, temporary
/// files and probes are removed, and an old directory that the fallback protocol of
/// [`StagedDir::commit`] had set aside is put back if the target is missing (the writer
/// died between its two renames), else removed. [`StagedDir::new`] and
/// [`check_output_target`](super::preflight::check_output_target) run this first; a reader
/// that finds its target missing may run it too. Leftovers of live processes (another writer
/// at work) are never touched.
pub fn recover(target: &Path) -> Result<()> {
    let name = name_of(target)?;
    let Some(name) = name.to_str() else {
        return Ok(());
    };
    sweep(&parent_of(target), Some(name))
}

/// [`recover`] for every target in `dir`: what dead writers left anywhere in an output
/// directory that delan writes many files into (`reproduce --out`).
pub fn sweep_dir(dir: &Path) -> Result<()> {
    sweep(dir, None)
}

fn sweep(parent: &Path, only: Option<&str>) -> Result<()> {
    let Ok(entries) = fs::read_dir(parent) else {
        return Ok(());
    };
    for entry in entries.flatten() {
        let file_name = entry.file_name();
        let Some((target, pid, kind)) = file_name.to_str().and_then(parse_leftover) else {
            continue;
        };
        if only.is_some_and(|n| n != target) || alive(pid) {
            continue;
        }
        let path = entry.path();
        let target = parent.join(&target);
        if kind == Leftover::Old && fs::symlink_metadata(&target).is_err() {
            fs::rename(&path, &target).map_err(|e| io_err(&path, e))?;
            sync_dir(parent)?;
        } else if entry.file_type().is_ok_and(|t| t.is_dir()) {
            fs::remove_dir_all(&path).map_err(|e| io_err(&path, e))?;
        } else {
            fs::remove_file(&path).map_err(|e| io_err(&path, e))?;
        }
    }
    Ok(())
}

/// A directory being written beside its target and put in place by [`StagedDir::commit`];
/// dropped uncommitted, it is removed and the target is untouched.
#[derive(Debug)]
pub struct StagedDir {
    target: PathBuf,
    staging: PathBuf,
    committed: bool,
}

impl StagedDir {
    /// Creates an empty staging directory beside `target` (same filesystem, so the final
    /// rename is atomic), after removing what dead writers of `target` left behind.
    /// The parent directory of `target` must exist.
    pub fn new(target: &Path) -> Result<Self> {
        recover(target)?;
        let staging = sibling(target, &unique_suffix("tmp"))?;
        fs::create_dir(&staging).map_err(|e| io_err(&staging, e))?;
        Ok(Self {
            target: target.to_path_buf(),
            staging,
            committed: false,
        })
    }

    /// The staging directory (files written here by other means are fsynced at commit).
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// The path `name` will have inside the staging directory; `name` must be a plain file
    /// name (no separator, not `.` or `..`).
    pub fn file_path(&self, name: &str) -> Result<PathBuf> {
        let plain = Path::new(name)
            .file_name()
            .is_some_and(|n| n == std::ffi::OsStr::new(name));
        if !plain {
            return Err(target_err(
                &self.target,
                format!("'{name}' is not a plain file name"),
            ));
        }
        Ok(self.staging.join(name))
    }

    /// Writes `bytes` to the new file `name` in the staging directory and fsyncs it.
    pub fn write_file(&self, name: &str, bytes: &[u8]) -> Result<()> {
        let path = self.file_path(name)?;
        let mut f = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(|e| io_err(&path, e))?;
        f.write_all(bytes)
            .and_then(|()| f.sync_all())
            .map_err(|e| io_err(&path, e))
    }

    /// Puts the staged directory in place of the target, atomically.
    ///
    /// Every regular file in it is fsynced, then the directory itself. With no target yet,
    /// one `rename`. With a target directory, Linux swaps the two in one
    /// `renameat2(RENAME_EXCHANGE)`; where that is refused (another OS, or a filesystem
    /// without exchange support), the old directory is renamed aside to
    /// `.<name>.old-<pid>-<n>` and the new one into place: a crash between those two renames
    /// leaves no target, and the next [`StagedDir::new`] for it puts the old one back. The
    /// parent is fsynced (if that fails, the swap is undone and the error returned, so an
    /// error always leaves the old artifact), then the old directory is removed (a crash
    /// before that leaves it as a hidden sibling that the next writer removes).
    pub fn commit(mut self) -> Result<()> {
        for entry in fs::read_dir(&self.staging).map_err(|e| io_err(&self.staging, e))? {
            let entry = entry.map_err(|e| io_err(&self.staging, e))?;
            let path = entry.path();
            if entry.file_type().is_ok_and(|t| t.is_file()) {
                File::open(&path)
                    .and_then(|f| f.sync_all())
                    .map_err(|e| io_err(&path, e))?;
            }
        }
        sync_dir(&self.staging)?;
        let parent = parent_of(&self.target);
        // Where the old directory went (None: there was none) and whether it went there by
        // exchange (else by rename aside); kept to undo the swap if it cannot be made durable.
        let old = match fs::symlink_metadata(&self.target) {
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                fs::rename(&self.staging, &self.target).map_err(|e| io_err(&self.target, e))?;
                None
            }
            Err(e) => return Err(io_err(&self.target, e)),
            Ok(m) if !m.is_dir() => {
                return Err(target_err(
                    &self.target,
                    "is not a directory; refusing to replace it",
                ))
            }
            Ok(_) => match exchange(&self.staging, &self.target) {
                Ok(()) => Some((self.staging.clone(), true)),
                Err(e) if exchange_unsupported(&e) => {
                    let aside = sibling(&self.target, &unique_suffix("old"))?;
                    fs::rename(&self.target, &aside).map_err(|e| io_err(&self.target, e))?;
                    if let Err(e) = fs::rename(&self.staging, &self.target) {
                        let _ = fs::rename(&aside, &self.target);
                        return Err(io_err(&self.target, e));
                    }
                    Some((aside, false))
                }
                Err(e) => return Err(io_err(&self.target, e)),
            },
        };
        if let Err(e) = sync_dir(&parent) {
            // The swap may not survive a crash: undo it, so an error always means the old
            // artifact is (still) the target; the staged one is then removed by Drop.
            match &old {
                None => {
                    let _ = fs::rename(&self.target, &self.staging);
                }
                Some((old, true)) => {
                    let _ = exchange(old, &self.target);
                }
                Some((old, false)) => {
                    let _ = fs::rename(&self.target, &self.staging);
                    let _ = fs::rename(old, &self.target);
                }
            }
            return Err(e);
        }
        self.committed = true;
        // The new artifact is in place and durable; the old one is debris now. If removing it
        // fails, the next writer's sweep removes it once this process has ended.
        if let Some((old, _)) = old {
            let _ = fs::remove_dir_all(&old);
        }
        Ok(())
    }
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.staging);
        }
    }
}

/// Swaps two directory entries in one step (Linux `renameat2(RENAME_EXCHANGE)`).
#[cfg(target_os = "linux")]
fn exchange(a: &Path, b: &Path) -> io::Result<()> {
    use std::ffi::CString;
    use std::os::unix::ffi::OsStrExt;
    let ca = CString::new(a.as_os_str().as_bytes())?;
    let cb = CString::new(b.as_os_str().as_bytes())?;
    // SAFETY: two NUL-terminated paths that outlive the call.
    let r = unsafe {
        libc::renameat2(
            libc::AT_FDCWD,
            ca.as_ptr(),
            libc::AT_FDCWD,
            cb.as_ptr(),
            libc::RENAME_EXCHANGE,
        )
    };
    if r == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

#[cfg(not(target_os = "linux"))]
fn exchange(_a: &Path, _b: &Path) -> io::Result<()> {
    Err(io::Error::from(io::ErrorKind::Unsupported))
}

/// Errors by which a system or filesystem says it has no exchanging rename.
fn exchange_unsupported(e: &io::Error) -> bool {
    #[cfg(unix)]
    if matches!(
        e.raw_os_error(),
        Some(libc::EINVAL) | Some(libc::ENOSYS) | Some(libc::EOPNOTSUPP)
    ) {
        return true;
    }
    e.kind() == io::ErrorKind::Unsupported
}

/// A file written under a temporary name beside its target and renamed over it by
/// [`AtomicFile::commit`]; dropped uncommitted, the temporary file is removed and the target
/// is untouched. Buffered; implements [`Write`] and [`Seek`].
#[derive(Debug)]
pub struct AtomicFile {
    target: PathBuf,
    temp: PathBuf,
    file: Option<BufWriter<File>>,
}

impl AtomicFile {
    /// Creates the temporary file `<parent>/.<stem>.tmp-<pid>-<n>.<extension>` for `target`
    /// (the extension kept, so a leftover of a killed writer is still recognised as what it
    /// is, e.g. a partial `.mcap` to recover).
    pub fn create(target: &Path) -> Result<Self> {
        check_replaceable_file(target)?;
        let temp = match (target.file_stem(), target.extension()) {
            (Some(stem), Some(ext)) => {
                let mut n = OsString::from(".");
                n.push(stem);
                n.push(unique_suffix("tmp"));
                n.push(".");
                n.push(ext);
                parent_of(target).join(n)
            }
            _ => sibling(target, &unique_suffix("tmp"))?,
        };
        let file = OpenOptions::new()
            .write(true)
            .read(true)
            .create_new(true)
            .open(&temp)
            .map_err(|e| io_err(&temp, e))?;
        Ok(Self {
            target: target.to_path_buf(),
            temp,
            file: Some(BufWriter::new(file)),
        })
    }

    /// The temporary file being written.
    pub fn temp_path(&self) -> &Path {
        &self.temp
    }

    /// The path the file will have after [`AtomicFile::commit`].
    pub fn target(&self) -> &Path {
        &self.target
    }

    fn inner(&mut self) -> io::Result<&mut BufWriter<File>> {
        self.file
            .as_mut()
            .ok_or_else(|| io::Error::other("atomic file already committed"))
    }

    /// Flushes and fsyncs the file, renames it over the target and fsyncs the directory.
    /// An error before the rename leaves the old target; one from the final directory fsync
    /// leaves the new file in place but perhaps not durable (a rename over a file cannot be
    /// undone).
    pub fn commit(mut self) -> Result<()> {
        let writer = self.file.take().expect("present until commit");
        let file = writer
            .into_inner()
            .map_err(|e| io_err(&self.temp, e.into_error()))?;
        file.sync_all().map_err(|e| io_err(&self.temp, e))?;
        drop(file);
        // Again at the last moment: a FIFO or device made at the target while the file was
        // written must not be replaced either.
        check_replaceable_file(&self.target)?;
        fs::rename(&self.temp, &self.target).map_err(|e| io_err(&self.target, e))?;
        // Renamed: nothing left for Drop to remove.
        self.temp = PathBuf::new();
        sync_dir(&parent_of(&self.target))
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.inner()?.write(buf)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.inner()?.flush()
    }
}

impl Seek for AtomicFile {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.inner()?.seek(pos)
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if !self.temp.as_os_str().is_empty() {
            self.file.take();
            let _ = fs::remove_file(&self.temp);
        }
    }
}

/// Writes `path` atomically: `write` fills a temporary file beside it, which is fsynced and
/// renamed over `path` only if `write` succeeds.
pub fn write_file_atomic(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> io::Result<()>,
) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    write(&mut f).map_err(|e| io_err(f.temp_path(), e))?;
    f.commit()
}

/// Writes `path` atomically through a writer that insists on opening a path itself (an
/// image encoder choosing the format by the extension): `write` gets the temporary file's
/// path, which keeps `path`'s extension, and the file is fsynced and renamed over `path`
/// only if `write` succeeds. Otherwise as [`write_file_atomic`].
pub fn write_path_atomic<E>(
    path: &Path,
    write: impl FnOnce(&Path) -> std::result::Result<(), E>,
) -> Result<()>
where
    E: Into<Box<dyn std::error::Error + Send + Sync>>,
{
    let f = AtomicFile::create(path)?;
    let temp = f.temp_path().to_path_buf();
    write(&temp).map_err(|e| io_err(&temp, io::Error::other(e)))?;
    f.commit()
}

/// What kind of thing a file type is, for a message; `None` for a regular file.
pub(super) fn special_kind(t: fs::FileType) -> Option<&'static str> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return Some("a FIFO (named pipe)");
        }
        if t.is_char_device() {
            return Some("a character device");
        }
        if t.is_block_device() {
            return Some("a block device");
        }
        if t.is_socket() {
            return Some("a socket");
        }
    }
    if t.is_symlink() {
        return Some("a symbolic link");
    }
    if t.is_dir() {
        return Some("a directory");
    }
    if t.is_file() {
        None
    } else {
        Some("not a regular file")
    }
}

/// Whether `path` may be replaced by a regular file: it does not exist or is one. A
/// directory, a symbolic link (renaming over it would replace the link, not what it points
/// to), a device, a FIFO or a socket is refused whatever `--force` says: delan replaces only
/// files it could have written.
pub(super) fn check_replaceable_file(path: &Path) -> Result<()> {
    match fs::symlink_metadata(path) {
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(describe_path_error(path, e)),
        Ok(m) => match special_kind(m.file_type()) {
            None => Ok(()),
            Some(what) if m.file_type().is_symlink() => Err(target_err(
                path,
                format!(
                    "is {what}{}; delan does not write through links: give the file itself",
                    link_target(path)
                ),
            )),
            Some(what) => Err(target_err(
                path,
                format!(
                    "is {what}, not a regular file; delan replaces only regular files, even \
                     with --force"
                ),
            )),
        },
    }
}

/// " to X" (or " to X, which does not exist") for a symbolic link, for messages.
pub(super) fn link_target(path: &Path) -> String {
    match fs::read_link(path) {
        Ok(to) if fs::metadata(path).is_ok() => format!(" to {}", to.display()),
        Ok(to) => format!(" to {}, which does not exist", to.display()),
        Err(_) => String::new(),
    }
}

/// An error reaching the output `path` in words: a symlink loop or a file in the middle of
/// the path is named as such (the OS's "no such file" or "not a directory" would mislead).
pub fn describe_path_error(path: &Path, e: io::Error) -> Error {
    path_error(path, e, target_err)
}

/// [`describe_path_error`] for a path a command reads: named as an input.
pub fn describe_input_error(path: &Path, e: io::Error) -> Error {
    path_error(path, e, input_err)
}

fn path_error(path: &Path, e: io::Error, role: fn(&Path, &'static str) -> Error) -> Error {
    #[cfg(unix)]
    match e.raw_os_error() {
        Some(libc::ELOOP) => {
            return role(path, "is a symbolic link loop (too many levels of links)")
        }
        Some(libc::ENOTDIR) => {
            return role(path, "a component of the path is a file, not a directory")
        }
        _ => {}
    }
    io_err(path, e)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        scratch_dir("artifact", name)
    }

    /// An empty scratch directory `delan-<suite>-<pid>-<name>` (the io tests' own).
    pub(crate) fn scratch_dir(suite: &str, name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("delan-{suite}-{}-{name}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    fn listing(dir: &Path) -> Vec<(String, String)> {
        let mut v: Vec<(String, String)> = fs::read_dir(dir)
            .unwrap()
            .map(|e| {
                let e = e.unwrap();
                (
                    e.file_name().to_string_lossy().into_owned(),
                    fs::read_to_string(e.path()).unwrap(),
                )
            })
            .collect();
        v.sort();
        v
    }

    /// The names in `dir`, sorted.
    pub(crate) fn siblings(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn utc_formats_known_instants() {
        assert_eq!(utc(0), "1970-01-01 00:00:00 UTC");
        assert_eq!(utc(951_782_400), "2000-02-29 00:00:00 UTC");
        assert_eq!(utc(1_765_760_778), "2025-12-15 01:06:18 UTC");
        assert_eq!(utc(4_102_444_799), "2099-12-31 23:59:59 UTC");
    }

    #[test]
    fn staged_dir_creates_then_replaces_and_cleans_up() {
        let d = scratch("staged");
        let target = d.join("ck");
        let s = StagedDir::new(&target).unwrap();
        s.write_file("a", b"1").unwrap();
        s.write_file("b", b"2").unwrap();
        s.commit().unwrap();
        assert_eq!(
            listing(&target),
            [("a".into(), "1".into()), ("b".into(), "2".into())]
        );
        let s = StagedDir::new(&target).unwrap();
        s.write_file("a", b"3").unwrap();
        s.commit().unwrap();
        // Exactly the new contents: the old `b` went with the old directory.
        assert_eq!(listing(&target), [("a".into(), "3".into())]);
        assert_eq!(siblings(&d), ["ck"]);
    }

    #[test]
    fn dropped_staged_dir_leaves_the_target_alone() {
        let d = scratch("dropped");
        let target = d.join("ck");
        fs::create_dir(&target).unwrap();
        fs::write(target.join("a"), "old").unwrap();
        {
            let s = StagedDir::new(&target).unwrap();
            s.write_file("a", b"new").unwrap();
        }
        assert_eq!(listing(&target), [("a".into(), "old".into())]);
        assert_eq!(siblings(&d), ["ck"]);
    }

    #[test]
    fn staged_dir_refuses_names_with_separators() {
        let d = scratch("names");
        let s = StagedDir::new(&d.join("ck")).unwrap();
        for bad in ["../x", "a/b", "..", ".", ""] {
            assert!(s.write_file(bad, b"x").is_err(), "{bad}");
        }
        s.write_file("ok.json", b"x").unwrap();
    }

    #[test]
    fn leftovers_of_dead_writers_are_swept_and_an_aside_target_restored() {
        let d = scratch("sweep");
        let target = d.join("ck");
        // pid 0x7fff_fff0 is far above pid_max: never alive.
        let dead = 0x7fff_fff0u32;
        fs::create_dir(d.join(format!(".ck.tmp-{dead}-1"))).unwrap();
        let aside = d.join(format!(".ck.old-{dead}-2"));
        fs::create_dir(&aside).unwrap();
        fs::write(aside.join("a"), "old").unwrap();
        // A live writer's staging directory (ours) must survive.
        let mine = d.join(format!(".ck.tmp-{}-3", std::process::id()));
        fs::create_dir(&mine).unwrap();
        recover(&target).unwrap();
        assert_eq!(listing(&target), [("a".into(), "old".into())]);
        let mut want = vec![
            "ck".to_string(),
            format!(".ck.tmp-{}-3", std::process::id()),
        ];
        want.sort();
        assert_eq!(siblings(&d), want);
    }

    #[test]
    fn atomic_file_replaces_only_on_commit() {
        let d = scratch("file");
        let p = d.join("rec.mcap");
        fs::write(&p, "old").unwrap();
        {
            let mut f = AtomicFile::create(&p).unwrap();
            f.write_all(b"partial").unwrap();
        }
        assert_eq!(fs::read_to_string(&p).unwrap(), "old");
        assert_eq!(siblings(&d), ["rec.mcap"]);
        write_file_atomic(&p, |w| w.write_all(b"new")).unwrap();
        assert_eq!(fs::read_to_string(&p).unwrap(), "new");
        let e = write_file_atomic(&p, |w| {
            w.write_all(b"half")?;
            Err(io::Error::other("disk on fire"))
        })
        .unwrap_err();
        assert!(e.to_string().contains("disk on fire"), "{e}");
        assert_eq!(fs::read_to_string(&p).unwrap(), "new");
        assert_eq!(siblings(&d), ["rec.mcap"]);
    }

    #[test]
    fn second_lock_names_the_holder_and_release_frees_it() {
        let d = scratch("lock");
        let target = d.join("ck");
        let first = ArtifactLock::acquire(&target).unwrap();
        assert_eq!(first.path(), d.join(".ck.lock"));
        // flock locks belong to open file descriptions, so a second open in the same
        // process conflicts just as another process would.
        let e = ArtifactLock::acquire(&target).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, Error::Locked { .. }), "{msg}");
        assert!(
            msg.contains(&format!("pid {}", std::process::id())),
            "{msg}"
        );
        assert!(msg.contains("since 20"), "{msg}");
        assert!(msg.contains(".ck.lock"), "{msg}");
        drop(first);
        assert!(!d.join(".ck.lock").exists());
        let again = ArtifactLock::acquire(&target).unwrap();
        drop(again);
    }

    #[test]
    fn a_stale_lock_file_does_not_block() {
        let d = scratch("stale");
        let target = d.join("ck");
        fs::write(
            d.join(".ck.lock"),
            "pid 999999\nstarted 1970-01-01 00:00:00 UTC (unix 0)\ncommand delan train\n",
        )
        .unwrap();
        let l = ArtifactLock::acquire(&target).unwrap();
        let text = fs::read_to_string(l.path()).unwrap();
        assert!(
            text.starts_with(&format!("pid {}\n", std::process::id())),
            "{text}"
        );
    }

    #[test]
    fn leftover_names_are_parsed_and_nothing_else() {
        let t = |n: &str| parse_leftover(n);
        assert_eq!(t(".ck.tmp-12-3"), Some(("ck".into(), 12, Leftover::Temp)));
        assert_eq!(
            t(".rec.tmp-12-30000.mcap"),
            Some(("rec.mcap".into(), 12, Leftover::Temp))
        );
        assert_eq!(t(".ck.old-7-1"), Some(("ck".into(), 7, Leftover::Old)));
        assert_eq!(
            t(".x.json.probe-7-1"),
            Some(("x.json".into(), 7, Leftover::Temp))
        );
        assert_eq!(
            t("data.npz.tmp4242"),
            Some(("data.npz".into(), 4242, Leftover::Temp))
        );
        for not_ours in [
            "ck",
            ".ck.lock",
            "notes.tmp12",
            ".ck.tmp-x-1",
            ".ck.tmp-12-",
            ".tmp-1-2",
            "data.npz.tmp",
            "offline-validation.json",
        ] {
            assert_eq!(t(not_ours), None, "{not_ours}");
        }
    }

    #[test]
    fn write_path_atomic_keeps_the_extension_and_the_old_file_on_failure() {
        let d = scratch("by-path");
        let png = d.join("fig.png");
        fs::write(&png, "old").unwrap();
        let e = write_path_atomic(&png, |tmp: &Path| {
            assert_eq!(tmp.extension().unwrap(), "png");
            fs::write(tmp, "ha")?;
            Err::<(), _>(io::Error::other("encoder failed"))
        })
        .unwrap_err();
        assert!(e.to_string().contains("encoder failed"), "{e}");
        assert_eq!(fs::read_to_string(&png).unwrap(), "old");
        write_path_atomic(&png, |tmp: &Path| fs::write(tmp, "new")).unwrap();
        assert_eq!(fs::read_to_string(&png).unwrap(), "new");
        assert_eq!(siblings(&d), ["fig.png"]);
    }
}
