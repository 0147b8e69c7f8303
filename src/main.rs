//! The `csbdem` command; everything lives in the library (see `csbdem::cli`).

fn main() -> std::process::ExitCode {
    csbdem::cli::main()
}
