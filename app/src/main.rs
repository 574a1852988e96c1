//! The `hairbrush` command-line entry point.

/// mimalloc instead of the system allocator: automerge allocates and frees a copy of every op it
/// walks when it applies a change, and the relay and its clients apply thousands of changes a
/// second. A replica applying 2,000 changes five at a time (`sync/examples/profile_apply.rs 1000 5`):
/// 4.5 % fewer instructions (callgrind) and 36–41 µs a change instead of 40–43 µs (five rounds
/// interleaved). The price is memory kept for reuse: the relay's peak RSS under the 50-session load
/// test 210 MiB instead of 155 MiB. Outputs do not depend on the allocator.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    prepare_environment();
    cap_vector_copies();
    if std::env::args_os()
        .nth(1)
        .is_some_and(|a| a == "serve" || a == "client" || a == "loadtest")
    {
        without_huge_pages();
    }
    match hairbrush_app::cli::run(std::env::args_os()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Environment the libraries read, set once before anything else runs (a value already in the
/// environment is kept):
///
/// - `RAYON_NUM_THREADS`: candle asks for its thread count on every matrix product, and with the
///   variable unset it counts the physical cores by reading `/proc/cpuinfo` each time (about 100 µs
///   a product when inference still went through candle). One thread for everything but training,
///   every available core for `train`.
/// - `NODEVICE_SELECT=1` when `XDG_RUNTIME_DIR` is unset (a headless machine, CI, a container):
///   Mesa's Vulkan device-selection layer would otherwise try to reach a Wayland compositor to
///   learn the default GPU, and libwayland prints `error: XDG_RUNTIME_DIR is invalid or not set`
///   twice per renderer — noise in front of a render that works. The renderer picks its adapter by
///   its own preference anyway.
fn prepare_environment() {
    let mut set: Vec<(&str, String)> = Vec::new();
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        let training = std::env::args_os().nth(1).is_some_and(|a| a == "train");
        let threads = if training {
            std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
        } else {
            1
        };
        set.push(("RAYON_NUM_THREADS", threads.to_string()));
    }
    if std::env::var_os("XDG_RUNTIME_DIR").is_none()
        && std::env::var_os("NODEVICE_SELECT").is_none()
    {
        set.push(("NODEVICE_SELECT", "1".to_string()));
    }
    for (key, value) in set {
        // SAFETY: this is the first thing `main` does: no other thread exists yet that could read
        // or write the environment concurrently.
        #[allow(unsafe_code)]
        unsafe {
            std::env::set_var(key, value);
        }
    }
}

/// `HAIRBRUSH_VECTOR_COPY=baseline|avx2|avx512`: the suggestion's per-strip loops run at most that
/// copy (`hairbrush_core::cpu`), to compare them on one machine or to rule one out; every copy
/// gives the same bits. Unset, the best copy the CPU has runs; another value is said and ignored.
fn cap_vector_copies() {
    let Some(value) = std::env::var_os("HAIRBRUSH_VECTOR_COPY") else {
        return;
    };
    match value
        .to_str()
        .and_then(hairbrush_core::cpu::Tier::from_name)
    {
        Some(cap) => hairbrush_core::cpu::set_tier_cap(cap),
        None => eprintln!(
            "note: HAIRBRUSH_VECTOR_COPY={} is not baseline, avx2 or avx512; ignored",
            value.to_string_lossy()
        ),
    }
}

/// Turns transparent huge pages off for this process (Linux; elsewhere nothing), for the relay,
/// its headless client and the load generator. They allocate and free at a high rate, and the
/// allocator asks for huge pages: every first touch of a fresh 2 MiB region then made the kernel
/// zero all of it, ~11 % of the load generator's CPU under the 50-session load test (`perf`:
/// `clear_page_erms` under `do_huge_pmd_anonymous_page`). With 4 KiB pages, five interleaved
/// pairs of 50-session runs gave a visible p99 of 27–80 ms against 66–127 ms, lower in each pair
/// (`MIMALLOC_ALLOW_THP=0`, which does the same). Pages already faulted in stay as they are.
fn without_huge_pages() {
    #[cfg(target_os = "linux")]
    {
        // SAFETY: prctl(PR_SET_THP_DISABLE) takes plain integers and changes only this process's
        // memory policy; a failure (an old kernel) leaves it as it was.
        #[allow(unsafe_code)]
        let _ = unsafe { libc::prctl(libc::PR_SET_THP_DISABLE, 1, 0, 0, 0) };
    }
}
