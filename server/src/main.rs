//! `spout-server`: the HTTP job service. Not built yet (see the service
//! issue); until then it refuses to start rather than pretend to serve.

fn main() {
    eprintln!("spout-server: the HTTP service is not implemented yet; use `spout run` offline");
    std::process::exit(2);
}
