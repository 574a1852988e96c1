//! The `hairbrush` command-line entry point.

fn main() -> std::process::ExitCode {
    match hairbrush_app::cli::run(std::env::args_os()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
