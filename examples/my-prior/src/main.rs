//! `my-delan`: delan's command line with this crate's prior, model kind and robot.
fn main() -> anyhow::Result<()> {
    delan_bench::main_with(my_prior::catalog()?)
}
