use std::process::ExitCode;

fn main() -> ExitCode {
    benchproc::memory::tune_allocator();
    match benchproc::cli::run() {
        Ok(code) => code,
        Err(err) => {
            eprintln!("benchproc: error: {err}");
            for cause in err.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::from(2)
        }
    }
}
