//! The `ropa` binary: parse flags, run, map the outcome to the documented exit codes
//! (0 success, 1 the job failed, 2 bad usage or configuration) and print the error chain on one line.

use std::process::ExitCode;

fn main() -> ExitCode {
    ropa::cli::main()
}
