//! `cargo bench -p wmr-bench`: the core benchmarks of `wmr_bench` (one controller step,
//! the 60 s in-process simulation) under the harness's own command line.

fn main() {
    wmr_bench::bench_main();
}
