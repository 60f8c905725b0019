fn main() {
    facereel::cli::quiet_broken_pipe();
    let cli = facereel::cli::parse_or_exit();
    std::process::exit(facereel::cli::run(cli));
}
