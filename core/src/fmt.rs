//! Logging shim: call sites write `trace!`/`debug!`/`warn!` and do not care whether defmt is enabled.
#![allow(unused_macros)]

#[cfg(feature = "defmt")]
macro_rules! trace { ($($t:tt)*) => { defmt::trace!($($t)*) }; }
#[cfg(not(feature = "defmt"))]
macro_rules! trace { ($($t:tt)*) => {{ let _ = || { let _ = ($($t)*); }; }}; }

#[cfg(feature = "defmt")]
macro_rules! debug { ($($t:tt)*) => { defmt::debug!($($t)*) }; }
#[cfg(not(feature = "defmt"))]
macro_rules! debug { ($($t:tt)*) => {{ let _ = || { let _ = ($($t)*); }; }}; }

#[cfg(feature = "defmt")]
macro_rules! warn { ($($t:tt)*) => { defmt::warn!($($t)*) }; }
#[cfg(not(feature = "defmt"))]
macro_rules! warn { ($($t:tt)*) => {{ let _ = || { let _ = ($($t)*); }; }}; }
