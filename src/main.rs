use clap::Parser;

fn main() {
    let cli = avatar::cli::Cli::parse();
    if let Err(e) = avatar::cli::run(cli) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
