use clap::Parser;

/// mimalloc keeps freed pages for reuse: the decimator's passes and fit allocate and free
/// large buffers many times, and glibc handed each one back to the kernel (page faults were an
/// eighth of a decimation's time).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    // SAFETY: nothing else runs yet, so no other thread reads the environment.
    unsafe { avatar::render::gpu::quiet_headless_probe() };
    let cli = avatar::cli::Cli::parse();
    if let Err(e) = avatar::cli::run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(avatar::cli::exit_code(&e));
    }
}
