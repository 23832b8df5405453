//! `talus`: the companion-computer command line.
fn main() {}
