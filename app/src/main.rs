//! The `hairbrush` command-line entry point.

fn main() -> std::process::ExitCode {
    pin_candle_threads();
    match hairbrush_app::cli::run(std::env::args_os()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// candle asks for its thread count on every matrix product, and with `RAYON_NUM_THREADS` unset it
/// counts the physical cores by reading `/proc/cpuinfo` each time: about 100 µs of a 180-µs
/// prediction (`cargo bench -p hairbrush-models --bench inference`, with and without the variable).
/// Setting the variable once, before anything else runs, makes the question free: one thread for
/// everything but training (the network is small and a suggestion runs on one core), every
/// available core for `train`. A value already in the environment is kept.
fn pin_candle_threads() {
    if std::env::var_os("RAYON_NUM_THREADS").is_some() {
        return;
    }
    let training = std::env::args_os().nth(1).is_some_and(|a| a == "train");
    let threads = if training {
        std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
    } else {
        1
    };
    // SAFETY: this is the first thing `main` does: no other thread exists yet that could read or
    // write the environment concurrently.
    #[allow(unsafe_code)]
    unsafe {
        std::env::set_var("RAYON_NUM_THREADS", threads.to_string());
    }
}
