fn main() {
    eprintln!("softgait: no subcommands yet");
    std::process::exit(2);
}
