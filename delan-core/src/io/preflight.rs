//! The checks a command runs on its paths before any work, so that a bad `--out` fails in a
//! second, not after an hour of training: [`check_output_target`] (what may be replaced,
//! and only with `--force`), [`lock_output_target`] (that check, the lock, the check again),
//! [`OutputDir`] (a directory that a run writes many files into) and [`check_input_file`].
//! The atomic writes and the lock themselves are [`super::artifact`]'s; this file builds on
//! them and they know nothing of it.
use super::artifact::{
    check_replaceable_file, describe_input_error, describe_path_error, input_err, io_err,
    link_target, name_of, parent_of, recover, sibling, special_kind, sweep_dir, target_err,
    unique_suffix, ArtifactLock,
};
use crate::error::{Error, Result};
use std::fs::{self, OpenOptions};
use std::io;
use std::path::{Path, PathBuf};

/// Whether `a` and `b` name the same existing file (same device and inode, whatever links
/// lead there).
#[cfg(unix)]
fn same_existing(a: &Path, b: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (fs::metadata(a), fs::metadata(b)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn same_existing(a: &Path, b: &Path) -> bool {
    matches!((a.canonicalize(), b.canonicalize()), (Ok(a), Ok(b)) if a == b)
}

/// What a command is about to write.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TargetKind<'a> {
    /// A single file (a recording, a report).
    File,
    /// A directory that, when it exists, may only be replaced if every entry in it has one
    /// of these names (the files of the artifact, e.g. a checkpoint's): `--force` must never
    /// swap away a directory that holds anything else.
    Dir(&'a [&'a str]),
}

/// [`check_output_target`], then [`ArtifactLock::acquire`] on `path`, then the check
/// again: a refused target leaves nothing beside it (no lock file beside a device), and the
/// second check, under the lock, is what holds against a concurrent writer. The lock lasts
/// as long as the returned value; every writer of a checkpoint or a dataset takes it so.
pub fn lock_output_target(
    path: &Path,
    force: bool,
    kind: TargetKind<'_>,
    inputs: &[&Path],
) -> Result<ArtifactLock> {
    check_output_target(path, force, kind, inputs)?;
    let lock = ArtifactLock::acquire(path)?;
    check_output_target(path, force, kind, inputs)?;
    Ok(lock)
}

/// The pre-flight check of an output path, before any work starts; every command that
/// writes a checkpoint, a recording or a dataset runs it (and [`AtomicFile`](crate::io::artifact::AtomicFile) repeats the
/// file-type part at create and commit). `path`:
///
/// - must not be a symbolic link (a loop, dangling, or to an existing artifact: the final
///   rename would replace the link, not its target) or hang below a file;
/// - if it exists, must be of `kind`: a regular file for [`TargetKind::File`] (never a
///   device, a FIFO or a socket, even with `force`), a directory holding only the
///   artifact's own files for [`TargetKind::Dir`], and is replaced only with `force`;
/// - must not be any of `inputs` (the run's own dataset, URDF, profile), nor for a
///   directory hold one of them;
/// - must have an existing parent directory in which this process can create files (tried,
///   not guessed: a probe file is created and removed).
///
/// Leftovers of dead writers of `path` ([`recover`]) are removed first.
pub fn check_output_target(
    path: &Path,
    force: bool,
    kind: TargetKind<'_>,
    inputs: &[&Path],
) -> Result<()> {
    name_of(path)?;
    match fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_symlink() => {
            // A loop is named as such by the error of following it.
            if let Err(e) = fs::metadata(path) {
                if let e @ Error::Target { .. } = describe_path_error(path, e) {
                    return Err(e);
                }
            }
            return Err(target_err(
                path,
                format!(
                    "is a symbolic link{}; delan does not write through links (the final \
                     rename would replace the link): give the target itself",
                    link_target(path)
                ),
            ));
        }
        Ok(m) => {
            match kind {
                TargetKind::File => {
                    if m.is_dir() {
                        return Err(target_err(path, "is a directory, a file is expected"));
                    }
                    check_replaceable_file(path)?;
                }
                TargetKind::Dir(_) if !m.is_dir() => {
                    return match special_kind(m.file_type()) {
                        None => Err(target_err(path, "is a file, a directory is expected")),
                        Some(what) => Err(target_err(
                            path,
                            format!("is {what}, a directory is expected"),
                        )),
                    };
                }
                _ => {}
            }
            if let Some(input) = inputs.iter().find(|i| {
                same_existing(path, i)
                    || (m.is_dir()
                        && matches!((path.canonicalize(), i.canonicalize()),
                                    (Ok(o), Ok(i)) if i.starts_with(&o)))
            }) {
                return Err(target_err(
                    path,
                    format!(
                        "is an input of this run ({}); refusing to overwrite it",
                        input.display()
                    ),
                ));
            }
            if !force {
                return Err(target_err(
                    path,
                    "already exists; pass --force to replace it",
                ));
            }
            if let TargetKind::Dir(allowed) = kind {
                for entry in fs::read_dir(path).map_err(|e| io_err(path, e))? {
                    let entry = entry.map_err(|e| io_err(path, e))?;
                    let name = entry.file_name();
                    let ok = entry.file_type().is_ok_and(|t| t.is_file())
                        && name.to_str().is_some_and(|n| allowed.contains(&n));
                    if !ok {
                        return Err(target_err(
                            path,
                            format!(
                                "holds '{}', which is not part of this kind of artifact \
                                 ({}); refusing to replace the directory even with --force",
                                name.to_string_lossy(),
                                allowed.join(", ")
                            ),
                        ));
                    }
                }
            }
        }
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => return Err(describe_path_error(path, e)),
    }
    let parent = parent_of(path);
    match fs::metadata(&parent) {
        Ok(m) if m.is_dir() => {}
        Ok(_) => {
            return Err(target_err(
                path,
                format!("its parent {} is not a directory", parent.display()),
            ))
        }
        Err(e) if e.kind() == io::ErrorKind::NotFound => {
            return Err(target_err(
                path,
                format!("its parent directory {} does not exist", parent.display()),
            ))
        }
        Err(e) => return Err(describe_path_error(&parent, e)),
    }
    recover(path)?;
    let probe = sibling(path, &unique_suffix("probe"))?;
    match OpenOptions::new().write(true).create_new(true).open(&probe) {
        Ok(f) => {
            drop(f);
            let _ = fs::remove_file(&probe);
            Ok(())
        }
        Err(e) => Err(target_err(
            path,
            format!("cannot create files in {}: {e}", parent.display()),
        )),
    }
}

/// An output directory that a command writes many files into (`reproduce --out`): created
/// if missing (with its parents), followed if it is a symbolic link to a directory,
/// cleared of what dead writers left in it ([`sweep_dir`]) and locked ([`ArtifactLock`] on
/// its resolved path) for as long as this value lives, so a second run into the same
/// directory fails at once naming the first. Each file in it is then written with
/// [`write_file_atomic`](crate::io::artifact::write_file_atomic) or
/// [`write_path_atomic`](crate::io::artifact::write_path_atomic).
#[derive(Debug)]
pub struct OutputDir {
    path: PathBuf,
    _lock: ArtifactLock,
}

impl OutputDir {
    /// Prepares and locks `dir` (see [`OutputDir`]).
    pub fn open(dir: &Path) -> Result<Self> {
        match fs::symlink_metadata(dir) {
            Ok(m) if m.file_type().is_symlink() => match fs::metadata(dir) {
                Ok(t) if t.is_dir() => {}
                Ok(_) => {
                    return Err(target_err(
                        dir,
                        format!(
                            "is a symbolic link{} to a file, a directory is expected",
                            link_target(dir)
                        ),
                    ))
                }
                Err(e) if e.kind() == io::ErrorKind::NotFound => {
                    return Err(target_err(
                        dir,
                        format!("is a dangling symbolic link{}", link_target(dir)),
                    ))
                }
                Err(e) => return Err(describe_path_error(dir, e)),
            },
            Ok(m) if !m.is_dir() => {
                let what = special_kind(m.file_type()).unwrap_or("a file");
                return Err(target_err(
                    dir,
                    format!("is {what}, a directory is expected"),
                ));
            }
            Ok(_) => {}
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                fs::create_dir_all(dir).map_err(|e| describe_path_error(dir, e))?;
            }
            Err(e) => return Err(describe_path_error(dir, e)),
        }
        let path = dir
            .canonicalize()
            .map_err(|e| describe_path_error(dir, e))?;
        let lock = ArtifactLock::acquire(&path).map_err(|e| match e {
            // Name the directory as the user gave it.
            Error::Locked { holder, .. } => Error::Locked {
                path: dir.to_path_buf(),
                holder,
            },
            e => e,
        })?;
        sweep_dir(&path)?;
        Ok(Self { path, _lock: lock })
    }

    /// The directory, resolved (no symbolic link in it).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Refuses, before any work, a file of `names` in the directory that a regular file
    /// could not replace (a directory, a symbolic link, a device, a FIFO, a socket), so
    /// that a run does not learn it only when it writes its results at the end.
    pub fn check_files<S: AsRef<str>>(&self, names: &[S]) -> Result<()> {
        for name in names {
            check_replaceable_file(&self.path.join(name.as_ref()))?;
        }
        Ok(())
    }
}

/// The pre-flight check of an input file: it must exist and be a file. A symlink loop, a
/// file in the middle of the path or a directory is named as such.
pub fn check_input_file(path: &Path) -> Result<()> {
    match fs::metadata(path) {
        Ok(m) if m.is_dir() => Err(input_err(path, "is a directory, a file is expected")),
        Ok(_) => Ok(()),
        Err(e) => Err(describe_input_error(path, e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::artifact::tests::{scratch_dir, siblings};
    use crate::io::artifact::write_file_atomic;

    fn scratch(name: &str) -> PathBuf {
        scratch_dir("preflight", name)
    }

    #[test]
    fn output_target_checks() {
        let d = scratch("check");
        let file = d.join("f");
        fs::write(&file, "x").unwrap();
        let ck = &["config.json", "model.safetensors"];
        let msg = |p: &Path, force, kind| {
            check_output_target(p, force, kind, &[])
                .unwrap_err()
                .to_string()
        };
        // A file where a directory is expected, and the reverse.
        assert!(msg(&file, true, TargetKind::Dir(ck)).contains("is a file"));
        assert!(msg(&d, true, TargetKind::File).contains("is a directory"));
        // Existing artifacts need --force.
        assert!(msg(&file, false, TargetKind::File).contains("--force"));
        check_output_target(&file, true, TargetKind::File, &[]).unwrap();
        // A directory with foreign files is never replaced.
        let out = d.join("out");
        fs::create_dir(&out).unwrap();
        fs::write(out.join("config.json"), "{}").unwrap();
        check_output_target(&out, true, TargetKind::Dir(ck), &[]).unwrap();
        fs::write(out.join("thesis.tex"), "").unwrap();
        let m = msg(&out, true, TargetKind::Dir(ck));
        assert!(
            m.contains("thesis.tex") && m.contains("even with --force"),
            "{m}"
        );
        // Missing parent, parent that is a file.
        assert!(msg(&d.join("no/such/x"), false, TargetKind::File).contains("does not exist"));
        assert!(msg(&file.join("x"), false, TargetKind::File).contains("not a directory"));
        // A new path in a writable directory is fine, and the probe leaves nothing behind.
        check_output_target(&d.join("new"), false, TargetKind::Dir(ck), &[]).unwrap();
        assert_eq!(siblings(&d), ["f", "out"]);
        assert!(check_output_target(Path::new("/"), true, TargetKind::File, &[]).is_err());
    }

    #[cfg(unix)]
    #[test]
    fn symlink_loop_is_named_as_such() {
        let d = scratch("loop");
        let a = d.join("a");
        std::os::unix::fs::symlink(d.join("b"), &a).unwrap();
        std::os::unix::fs::symlink(&a, d.join("b")).unwrap();
        let m = check_output_target(&a, true, TargetKind::File, &[])
            .unwrap_err()
            .to_string();
        assert!(m.contains("symbolic link loop"), "{m}");
        let m = check_input_file(&a).unwrap_err().to_string();
        assert!(
            m.contains("symbolic link loop") && m.starts_with("input "),
            "{m}"
        );
        assert!(check_input_file(&d)
            .unwrap_err()
            .to_string()
            .contains("is a directory"));
        let e = check_input_file(&d.join("none")).unwrap_err();
        assert!(matches!(e, Error::Io { .. }), "{e}");
    }

    /// Issue 32 defect 2: a FIFO, a socket or a device is never replaced, `force` or not,
    /// by the check or by the atomic writer itself.
    #[cfg(unix)]
    #[test]
    fn special_files_are_never_replaced() {
        use std::os::unix::fs::FileTypeExt;
        let d = scratch("special");
        let fifo = d.join("f.mcap");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: a NUL-terminated path that outlives the call.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0);
        let sock = d.join("s.npz");
        let _listener = std::os::unix::net::UnixListener::bind(&sock).unwrap();
        for (p, what) in [
            (fifo.as_path(), "FIFO"),
            (sock.as_path(), "socket"),
            (Path::new("/dev/null"), "character device"),
        ] {
            for force in [false, true] {
                let m = check_output_target(p, force, TargetKind::File, &[])
                    .unwrap_err()
                    .to_string();
                assert!(m.contains(what) && m.contains("not a regular file"), "{m}");
            }
            let m = write_file_atomic(p, |w| w.write_all(b"x"))
                .unwrap_err()
                .to_string();
            assert!(m.contains(what), "{m}");
            let m = check_output_target(p, true, TargetKind::Dir(&["a"]), &[])
                .unwrap_err()
                .to_string();
            assert!(m.contains(what), "{m}");
        }
        assert!(fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo());
        assert!(fs::symlink_metadata(&sock).unwrap().file_type().is_socket());
        assert!(fs::metadata("/dev/null")
            .unwrap()
            .file_type()
            .is_char_device());
    }

    /// Issue 32 defect 3: an output that is one of the run's inputs (by any name) is
    /// refused, and so is a directory holding one.
    #[cfg(unix)]
    #[test]
    fn an_input_of_the_run_is_never_an_output() {
        let d = scratch("inputs");
        let urdf = d.join("arm.urdf");
        fs::write(&urdf, "<robot/>").unwrap();
        let hard = d.join("hard.urdf");
        fs::hard_link(&urdf, &hard).unwrap();
        for p in [&urdf, &hard] {
            let m = check_output_target(p, true, TargetKind::File, &[&urdf])
                .unwrap_err()
                .to_string();
            assert!(m.contains("is an input of this run"), "{m}");
        }
        let ck = d.join("ck");
        fs::create_dir(&ck).unwrap();
        let data = ck.join("config.json");
        fs::write(&data, "{}").unwrap();
        let m = check_output_target(&ck, true, TargetKind::Dir(&["config.json"]), &[&data])
            .unwrap_err()
            .to_string();
        assert!(m.contains("is an input of this run"), "{m}");
        check_output_target(&d.join("other.mcap"), true, TargetKind::File, &[&urdf]).unwrap();
        assert_eq!(fs::read_to_string(&urdf).unwrap(), "<robot/>");
    }

    /// Issue 32 defect 4: a symlinked output (dangling, to a file, to a directory) is
    /// refused by the pre-flight check, naming what it points to.
    #[cfg(unix)]
    #[test]
    fn symlinked_outputs_are_refused_up_front() {
        let d = scratch("links");
        let ck = d.join("ck");
        fs::create_dir(&ck).unwrap();
        fs::write(ck.join("a"), "1").unwrap();
        let to_ck = d.join("to-ck");
        std::os::unix::fs::symlink(&ck, &to_ck).unwrap();
        let dangling = d.join("dangling");
        std::os::unix::fs::symlink(d.join("nowhere"), &dangling).unwrap();
        for (link, kind, want) in [
            (&to_ck, TargetKind::Dir(&["a"]), "symbolic link to"),
            (&dangling, TargetKind::Dir(&["a"]), "which does not exist"),
            (&dangling, TargetKind::File, "which does not exist"),
        ] {
            let m = check_output_target(link, true, kind, &[])
                .unwrap_err()
                .to_string();
            assert!(m.contains(want), "{m}");
        }
        let m = write_file_atomic(&dangling, |w| w.write_all(b"x"))
            .unwrap_err()
            .to_string();
        assert!(m.contains("symbolic link"), "{m}");
        assert!(!d.join("nowhere").exists());
    }

    /// Issue 32: the output directory of a many-file writer is locked (a second opener is
    /// refused naming the first), swept of dead writers' temporaries, and followed when it
    /// is a link to a directory but refused when the link dangles.
    #[cfg(unix)]
    #[test]
    fn output_dir_is_locked_swept_and_resolved() {
        let d = scratch("outdir");
        let out = d.join("results");
        let dead = 0x7fff_fff0u32;
        fs::create_dir(&out).unwrap();
        let stale = out.join(format!(".REPORT.tmp-{dead}-1.md"));
        fs::write(&stale, "half").unwrap();
        let first = OutputDir::open(&out).unwrap();
        assert!(!stale.exists());
        let link = d.join("link");
        std::os::unix::fs::symlink(&out, &link).unwrap();
        // The same directory through a link is the same lock.
        let e = OutputDir::open(&link).unwrap_err();
        assert!(matches!(e, Error::Locked { .. }), "{e}");
        assert!(
            e.to_string()
                .contains(&format!("pid {}", std::process::id())),
            "{e}"
        );
        drop(first);
        let again = OutputDir::open(&link).unwrap();
        assert_eq!(again.path(), out.canonicalize().unwrap());
        drop(again);
        let dangling = d.join("dangling");
        std::os::unix::fs::symlink(d.join("nowhere"), &dangling).unwrap();
        let m = OutputDir::open(&dangling).unwrap_err().to_string();
        assert!(m.contains("dangling"), "{m}");
        // A missing parent is named as such, not as the lock file.
        let m = ArtifactLock::acquire(&d.join("no/such/ck"))
            .unwrap_err()
            .to_string();
        assert!(
            m.contains("parent directory") && !m.contains(".ck.lock"),
            "{m}"
        );
    }
}
