//! The npz reader's memory bounds, under a global allocator that refuses every allocation
//! larger than [`LIMIT`], as a machine without the memory would: a deflate bomb is refused
//! before anything large is allocated, and a member within the bound that cannot be
//! allocated is an error naming it, not an abort (before, both aborted the process here).
use delan_core::dataset::npz::{read_npz, MAX_NPZ_VALUES};
use std::alloc::{GlobalAlloc, Layout, System};
use std::path::PathBuf;

#[path = "common/zeros_npz.rs"]
mod zeros;
use zeros::zeros_npz;

/// Largest single allocation this test binary grants, bytes.
const LIMIT: usize = 64 << 20;

struct Refusing;

unsafe impl GlobalAlloc for Refusing {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > LIMIT {
            return std::ptr::null_mut();
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > LIMIT {
            return std::ptr::null_mut();
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Refusing = Refusing;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("delan-npz-alloc-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

#[test]
fn a_deflate_bomb_is_refused_before_it_is_inflated() {
    let max = MAX_NPZ_VALUES as u64;
    // One member one value past the bound: about 1 MB on disk, 1 GiB inflated.
    let p = tmp("bomb.npz");
    zeros_npz(&p, &[("a/q.npy", max + 1)]);
    assert!(std::fs::metadata(&p).unwrap().len() < 2 << 20);
    let e = read_npz(&p).unwrap_err().to_string();
    std::fs::remove_file(&p).unwrap();
    assert!(
        e.contains("bomb.npz")
            && e.contains("member 'a/q.npy'")
            && e.contains(&format!("{MAX_NPZ_VALUES} values")),
        "{e}"
    );
}

/// Members within the bound each but past it together, as the 1.5 MB bomb was
/// (four members of 375 MB): refused from the sizes the archive declares, before the first
/// is inflated. Before, the first member's 358 MB were allocated (here: refused by the
/// allocator, so the error was "cannot allocate"; in `delan eval`, a 4.4 GB peak).
#[test]
fn an_archive_declaring_more_than_the_bound_in_all_is_refused_before_any_member_is_read() {
    let third = MAX_NPZ_VALUES as u64 / 3 + 1;
    let p = tmp("four.npz");
    let names = ["a/q.npy", "a/qd.npy", "a/qdd.npy", "a/tau.npy"];
    let members: Vec<(&str, u64)> = names.iter().map(|n| (*n, third)).collect();
    zeros_npz(&p, &members);
    let e = read_npz(&p).unwrap_err().to_string();
    std::fs::remove_file(&p).unwrap();
    assert!(
        e.contains("four.npz")
            && e.contains("its 4 members inflate to")
            && e.contains(&format!("{MAX_NPZ_VALUES} values")),
        "{e}"
    );
}

#[test]
fn a_member_within_the_bound_that_cannot_be_allocated_is_an_error_naming_it() {
    // 16 Mi values, 128 MiB as f64: within MAX_NPZ_VALUES, past what this binary grants.
    let len = 16u64 << 20;
    assert!(len < MAX_NPZ_VALUES as u64 && len * 8 > LIMIT as u64);
    let p = tmp("big.npz");
    zeros_npz(&p, &[("run/tau.npy", len)]);
    let e = read_npz(&p).unwrap_err().to_string();
    std::fs::remove_file(&p).unwrap();
    assert!(
        e.contains("big.npz")
            && e.contains("member 'run/tau.npy'")
            && e.contains(&format!("cannot allocate {len} values"))
            && e.contains(&format!("{MAX_NPZ_VALUES} values")),
        "{e}"
    );
    // What fits is read as ever.
    let p = tmp("fits.npz");
    zeros_npz(&p, &[("run/tau.npy", 1 << 20)]);
    let a = read_npz(&p).unwrap();
    std::fs::remove_file(&p).unwrap();
    assert_eq!(a[0].1.shape, [1 << 20]);
    assert!(a[0].1.data.iter().all(|v| *v == 0.0));
}

#[test]
fn samples_this_process_cannot_hold_are_an_error_not_an_abort() {
    // Three trajectories of 24 MB a field, each within what this binary grants; their
    // samples would be one 72 MB array a field (before, Samples::from_trajectories grew its
    // arrays infallibly and the process aborted: `delan eval` on a dataset near the npz bound
    // under a memory limit).
    use delan_core::dataset::{Samples, Trajectory};
    let n = 2;
    let len = 3usize << 19; // 1.5 Mi samples, 3 Mi values a field
    assert!(len * n * 8 <= LIMIT && 3 * len * n * 8 > LIMIT);
    let traj = |label: &str| Trajectory {
        label: label.into(),
        n_dof: n,
        t: None,
        q: vec![0.0; len * n],
        qd: vec![0.0; len * n],
        qdd: vec![0.0; len * n],
        tau: vec![0.0; len * n],
        truth: None,
    };
    let (a, b, c) = (traj("a"), traj("b"), traj("c"));
    let e = Samples::from_trajectories(&[&a, &b, &c]).unwrap_err();
    assert!(matches!(e, delan_core::Error::OutOfMemory { .. }), "{e}");
    let s = e.to_string();
    assert!(
        s.contains(
            "not enough memory: the q of 4718592 samples (3 trajectories) needs 75497472 bytes"
        ),
        "{s}"
    );
    // Two fit (48 MB a field).
    assert_eq!(
        Samples::from_trajectories(&[&a, &b]).unwrap().len(),
        2 * len
    );
}
