//! Prints the known-answer vectors' DIGEST lines (`ConeScene::VECTORS`: the cone, the pit, and the
//! cone on the ring and the triangulated bases), so `cargo xtask qemu` can compare other Linux
//! targets (aarch64 under qemu-user) with the host bit for bit.
use talus_core::Cell;
use talus_core::selftest::{self, ConeScene, Digest};

fn main() {
    for s in ConeScene::VECTORS {
        let mut depth = vec![0u16; s.pixels()];
        let mut mask = vec![0u8; s.pixels()];
        let mut cells = vec![Cell::default(); 4096];
        match selftest::run(&s, &mut depth, &mut mask, &mut cells) {
            Ok(m) => println!("{}", Digest::from(&m)),
            Err(e) => {
                eprintln!("selftest failed: {e:?}");
                std::process::exit(1);
            }
        }
    }
}
