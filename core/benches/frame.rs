//! Core benchmark: one 1280x720 frame, one heap covering about a quarter of it (run by `cargo xtask bench`).
fn main() {
    println!("see xtask");
}
