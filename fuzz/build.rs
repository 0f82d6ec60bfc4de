//! The fuzz binaries link the native libraries of the crates they fuzz (MuJoCo through the
//! runtime, ONNX Runtime through policy-export): the workspace's rpath embedding.

#[path = "../build/rpath.rs"]
mod rpath;

fn main() {
    rpath::main();
}
