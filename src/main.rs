use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = ugv_fdi::cli::Cli::parse();
    match ugv_fdi::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
