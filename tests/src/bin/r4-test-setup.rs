//! The tests' own packages from PyPI and npm, installed once under the target folder by the
//! same functions the tests call (so the two cannot disagree on what is installed where):
//! tools/test.sh runs this before `cargo test`, so a registry that cannot be reached stops the
//! set-up at once instead of failing tests one by one. Not part of the product.

use std::time::Instant;

fn main() {
    let t0 = Instant::now();
    let mcap = r4_system_tests::python_with_mcap();
    println!(
        "Python MCAP readers (mcap, mcap-ros2-support): {}",
        mcap.display()
    );
    let client = r4_system_tests::python_with_r4_client();
    println!("r4_client with iceoryx2 and numpy: {}", client.display());
    let node = r4_system_tests::node_modules_with_foxglove();
    println!(
        "Foxglove's npm packages ({}): {}",
        r4_system_tests::FOXGLOVE_NPM.join(" "),
        node.display()
    );
    println!("ready in {:.0} s", t0.elapsed().as_secs_f64());
}
