use clap::Parser;

fn main() {
    facereel::cli::quiet_broken_pipe();
    let cli = facereel::cli::Cli::parse();
    std::process::exit(facereel::cli::run(cli));
}
