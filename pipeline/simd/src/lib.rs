//! Which instruction set the hand-written kernels of `decoder` and `agent` take: AVX-512,
//! AVX2 + FMA, or the baseline (SSE2 on x86_64, whatever the target has elsewhere).
//!
//! The level is the best the CPU has, unless the environment variable [`ENV`]
//! (`MAKE_PAPER_SIMD=baseline|avx2|avx512`) asks for a lower one. That lets one machine run,
//! and its tests compare, every path it supports. A level the CPU lacks is never taken: the
//! kernels would fault. `make-paper` refuses such a value at start ([`from_env`]); a library
//! caller that never checks gets the CPU's best.
//!
//! The level is read once per process and cached; [`force`] changes it (tests comparing the
//! paths in one process). Kernels ask [`level`] at every call, an atomic load.

use std::sync::atomic::{AtomicU8, Ordering};

/// The environment variable that lowers the level.
pub const ENV: &str = "MAKE_PAPER_SIMD";

/// An instruction-set level, lowest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Level {
    /// What the target guarantees: SSE2 on x86_64.
    Baseline,
    /// AVX2 with FMA (256-bit vectors, fused multiply-add).
    Avx2,
    /// AVX-512F, with AVX2 and FMA.
    Avx512,
}

impl Level {
    pub const ALL: [Level; 3] = [Level::Baseline, Level::Avx2, Level::Avx512];

    /// The name [`ENV`] takes.
    pub fn name(self) -> &'static str {
        match self {
            Level::Baseline => "baseline",
            Level::Avx2 => "avx2",
            Level::Avx512 => "avx512",
        }
    }

    pub fn parse(name: &str) -> Option<Level> {
        Level::ALL.into_iter().find(|l| l.name() == name.trim().to_ascii_lowercase())
    }

    /// The platform string a store key records: the target architecture and this level
    /// (`x86_64-avx512`, `x86_64-avx2`, `x86_64-sse2`; the bare architecture elsewhere).
    pub fn platform(self) -> &'static str {
        if cfg!(target_arch = "x86_64") {
            match self {
                Level::Baseline => "x86_64-sse2",
                Level::Avx2 => "x86_64-avx2",
                Level::Avx512 => "x86_64-avx512",
            }
        } else {
            std::env::consts::ARCH
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SimdError {
    #[error("{ENV}={value:?}: expected one of baseline, avx2, avx512")]
    Unknown { value: String },
    #[error("{ENV}={}: this CPU supports at most {}", .asked.name(), .best.name())]
    Unsupported { asked: Level, best: Level },
}

/// The best level this CPU supports.
pub fn detected() -> Level {
    #[cfg(target_arch = "x86_64")]
    {
        let avx2 = std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
        if avx2 && std::is_x86_feature_detected!("avx512f") {
            Level::Avx512
        } else if avx2 {
            Level::Avx2
        } else {
            Level::Baseline
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        Level::Baseline
    }
}

/// The level [`ENV`] asks for, checked against the CPU; `None` when it is not set.
pub fn from_env() -> Result<Option<Level>, SimdError> {
    let Ok(value) = std::env::var(ENV) else { return Ok(None) };
    let asked = Level::parse(&value).ok_or(SimdError::Unknown { value })?;
    let best = detected();
    if asked > best {
        return Err(SimdError::Unsupported { asked, best });
    }
    Ok(Some(asked))
}

const UNSET: u8 = u8::MAX;
static LEVEL: AtomicU8 = AtomicU8::new(UNSET);

fn encode(level: Level) -> u8 {
    level as u8
}

fn decode(v: u8) -> Level {
    Level::ALL[v as usize]
}

/// The level the kernels take now.
pub fn level() -> Level {
    match LEVEL.load(Ordering::Relaxed) {
        UNSET => {
            let level = from_env().ok().flatten().unwrap_or_else(detected);
            LEVEL.store(encode(level), Ordering::Relaxed);
            level
        }
        v => decode(v),
    }
}

/// Sets the level for the whole process from now on (kernels already running finish on
/// theirs); refuses one the CPU lacks.
pub fn force(level: Level) -> Result<(), SimdError> {
    let best = detected();
    if level > best {
        return Err(SimdError::Unsupported { asked: level, best });
    }
    LEVEL.store(encode(level), Ordering::Relaxed);
    Ok(())
}

/// The levels this CPU supports, lowest first.
pub fn supported() -> impl Iterator<Item = Level> {
    let best = detected();
    Level::ALL.into_iter().filter(move |l| *l <= best)
}

/// Whether the kernels may use AVX2 + FMA now.
pub fn avx2() -> bool {
    level() >= Level::Avx2
}

/// Whether the kernels may use AVX-512F (with AVX2 and FMA) now.
pub fn avx512() -> bool {
    level() >= Level::Avx512
}

/// Defines `$name`, which runs `$imp` inlined into an AVX2 + FMA `target_feature` function
/// when [`avx2`] allows it: the loops then use 256-bit vectors and `mul_add` becomes one
/// `vfmadd`. Otherwise `$imp` runs as compiled for the baseline. One const generic parameter
/// may be passed through (`fn name<const N: usize>(...) => imp`).
#[macro_export]
macro_rules! avx2_dispatch {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($a:ident: $t:ty),* $(,)?) => $imp:ident) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name($($a: $t),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[allow(clippy::too_many_arguments)]
                #[target_feature(enable = "avx2,fma")]
                unsafe fn fast($($a: $t),*) {
                    $imp($($a),*)
                }
                if $crate::avx2() {
                    // SAFETY: the CPU has the enabled features (`avx2` never exceeds them).
                    unsafe { fast($($a),*) };
                    return;
                }
            }
            $imp($($a),*)
        }
    };
    ($(#[$m:meta])* $vis:vis fn $name:ident<const $c:ident: usize>($($a:ident: $t:ty),* $(,)?) => $imp:ident) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name<const $c: usize>($($a: $t),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[allow(clippy::too_many_arguments)]
                #[target_feature(enable = "avx2,fma")]
                unsafe fn fast<const $c: usize>($($a: $t),*) {
                    $imp::<$c>($($a),*)
                }
                if $crate::avx2() {
                    // SAFETY: the CPU has the enabled features (`avx2` never exceeds them).
                    unsafe { fast::<$c>($($a),*) };
                    return;
                }
            }
            $imp::<$c>($($a),*)
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_levels_are_ordered() {
        for l in Level::ALL {
            assert_eq!(Level::parse(l.name()), Some(l));
        }
        assert_eq!(Level::parse(" AVX2 "), Some(Level::Avx2));
        assert_eq!(Level::parse("sse4"), None);
        assert!(Level::Baseline < Level::Avx2 && Level::Avx2 < Level::Avx512);
    }

    #[test]
    fn forcing_takes_every_supported_level_and_refuses_the_others() {
        for l in Level::ALL {
            if l <= detected() {
                force(l).unwrap();
                assert_eq!(level(), l);
                assert_eq!((avx2(), avx512()), (l >= Level::Avx2, l >= Level::Avx512));
            } else {
                assert_eq!(force(l), Err(SimdError::Unsupported { asked: l, best: detected() }));
            }
        }
        assert_eq!(supported().last(), Some(detected()));
    }
}
