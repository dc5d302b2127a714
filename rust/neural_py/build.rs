// Find libtorch where pip puts it: site-packages/torch/lib beside this module's folder.
fn main() {
    println!("cargo:rustc-link-arg=-Wl,-rpath,$ORIGIN/../torch/lib");
}
