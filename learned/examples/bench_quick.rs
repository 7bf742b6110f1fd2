//! Quick latency check of the full-size model (the CLI's `capstan policy bench` is the real one).
fn main() {
    for engine in [capstan_learned::EncoderEngine::Gemm, capstan_learned::EncoderEngine::Candle] {
        let r =
            capstan_learned::bench::run_bench(capstan_learned::ReleasedTask::Pick, engine, 10, &|s| eprintln!("{s}"))
                .unwrap();
        println!("{}", serde_json::to_string_pretty(&r).unwrap());
    }
}
