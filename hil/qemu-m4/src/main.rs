//! Cortex-M4 firmware: measures talus-core's reference cone and pit and prints the results' digests over
//! semihosting, so the host can check the fixed-point path is bit-identical on this target.
#![no_std]
#![no_main]

use core::panic::PanicInfo;
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use talus_core::Cell;
use talus_core::selftest::{self, ConeScene, Digest};
// With feature `defmt`, talus-core's log calls go to this logger (binary frames on semihosting stdout,
// which the host ignores); the DIGEST line is printed as text either way.
#[cfg(feature = "defmt")]
use defmt_semihosting as _;

const PIXELS: usize = 96 * 72;

#[entry]
fn main() -> ! {
    let mut depth = [0u16; PIXELS];
    let mut mask = [0u8; PIXELS];
    let mut cells = [Cell::default(); 4096];
    for scene in ConeScene::VECTORS {
        match selftest::run(&scene, &mut depth, &mut mask, &mut cells) {
            Ok(m) => hprintln!("{}", Digest::from(&m)),
            Err(e) => {
                hprintln!("SELFTEST FAILED {:?}", e);
                debug::exit(debug::EXIT_FAILURE);
            }
        }
    }
    debug::exit(debug::EXIT_SUCCESS);
    loop {}
}

#[panic_handler]
fn panic(info: &PanicInfo) -> ! {
    hprintln!("PANIC {}", info);
    debug::exit(debug::EXIT_FAILURE);
    loop {}
}
