//! `delan`: train, evaluate and benchmark Deep Lagrangian Networks, check rigid-body dynamics,
//! and rerun the thesis experiments; the shipped binary knows the shipped catalog (priors, model kinds, robots).

// Feature `mimalloc` (default): the shipped binary allocates with it, as delan-core's benches do.
#[cfg(feature = "mimalloc")]
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> anyhow::Result<()> {
    delan_bench::main_with(delan_control::Catalog::builtin())
}
