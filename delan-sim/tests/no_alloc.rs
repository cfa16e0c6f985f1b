//! After `Data::new` (and `Simulator::new`) nothing allocates: every algorithm and the
//! simulator step run under a counting global allocator that must see zero allocations.
mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use delan_sim::{
    aba, coriolis, crba, forward_kinematics, gravity, kinetic_energy, nonlinear_effects,
    potential_energy, rnea, update_frame_placements, Data, Friction, Integrator, SensorNoise,
    Simulator, SimulatorConfig,
};

struct Counting;

thread_local! {
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations(f: impl FnOnce()) -> usize {
    let before = ALLOCS.with(|c| c.get());
    f();
    ALLOCS.with(|c| c.get()) - before
}

#[test]
fn algorithms_and_steps_do_not_allocate() {
    // The counter sees allocations at all.
    assert!(allocations(|| drop(std::hint::black_box(vec![1u8; 3]))) >= 1);
    for (name, model) in common::all_models() {
        let n = model.nv();
        let mut data = Data::new(&model);
        let q: Vec<f64> = (0..n).map(|i| 0.1 * i as f64).collect();
        let qd: Vec<f64> = (0..n).map(|i| 0.2 - 0.05 * i as f64).collect();
        let qdd: Vec<f64> = (0..n).map(|i| 0.3 * (i as f64).sin()).collect();
        let mut sims: Vec<Simulator> = [Integrator::Rk4, Integrator::SemiImplicitEuler]
            .into_iter()
            .map(|integrator| {
                let config = SimulatorConfig::new(1e-3)
                    .integrator(integrator)
                    .friction(Friction::from_model(&model))
                    .noise(SensorNoise {
                        q_std: 1e-3,
                        qd_std: 1e-2,
                        qdd_std: 1e-1,
                        seed: 7,
                    });
                Simulator::new(model.clone(), config).unwrap()
            })
            .collect();
        let count = allocations(|| {
            for _ in 0..10 {
                rnea(&model, &mut data, &q, &qd, &qdd);
                nonlinear_effects(&model, &mut data, &q, &qd);
                coriolis(&model, &mut data, &q, &qd);
                gravity(&model, &mut data, &q);
                crba(&model, &mut data, &q);
                aba(&model, &mut data, &q, &qd, &qdd);
                forward_kinematics(&model, &mut data, &q);
                update_frame_placements(&model, &mut data);
                kinetic_energy(&model, &mut data, &q, &qd);
                potential_energy(&model, &mut data, &q);
                for sim in &mut sims {
                    sim.step(&qdd).unwrap();
                    sim.energy();
                }
            }
        });
        assert_eq!(count, 0, "{name}: {count} allocations");
    }
}
