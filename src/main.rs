//! The `beltrami` command line: parses arguments, loads the config, runs the
//! library's jobs and prints. Exit codes: 0 all jobs succeeded, 1 some job
//! failed, 2 usage or config error, 130 interrupted (docs/hardening.md).

mod cli;

fn main() {
    std::process::exit(cli::main());
}
