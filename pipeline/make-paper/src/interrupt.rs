//! Ctrl-C and SIGTERM stop a run cleanly: no new instance starts, each running rollout saves a
//! checkpoint at the end of its episode and stops, short stages finish, and the process exits
//! with 130 or 143. Running the same command again continues from there. A second signal
//! ends the process at once (the store stays consistent: uncommitted work is never visible).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

use signal_hook::consts::{SIGINT, SIGTERM};
use signal_hook::flag;

/// Installs the handlers; the returned flag holds the number of the first signal (0: none).
pub fn install(quiet: bool) -> std::io::Result<Arc<AtomicUsize>> {
    let stop = Arc::new(AtomicUsize::new(0));
    let armed = Arc::new(AtomicBool::new(false));
    for signal in [SIGINT, SIGTERM] {
        // Registered first, so that it sees the flag the first signal sets only from the second on.
        flag::register_conditional_shutdown(signal, 128 + signal, Arc::clone(&armed))?;
        flag::register(signal, Arc::clone(&armed))?;
        flag::register_usize(signal, Arc::clone(&stop), signal as usize)?;
    }
    if !quiet {
        let watched = Arc::clone(&stop);
        std::thread::spawn(move || {
            while watched.load(Ordering::SeqCst) == 0 {
                std::thread::sleep(Duration::from_millis(100));
            }
            eprintln!(
                "\n{}: stopping (rollouts checkpoint at the end of their episode; once more to stop at once)",
                name(watched.load(Ordering::SeqCst))
            );
        });
    }
    Ok(stop)
}

pub fn name(signal: usize) -> &'static str {
    match signal as i32 {
        SIGINT => "SIGINT",
        SIGTERM => "SIGTERM",
        _ => "a signal",
    }
}
