//! Writes a synthetic data set in the generator's format, for trying
//! `pvla train` / `pvla eval` before the WidowX sim's generator is at hand:
//!
//! `cargo run -p pvla-training --example synthetic_dataset -- DIR N SEED [WIDTH HEIGHT]`
#![allow(clippy::unwrap_used)]

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() != 3 && args.len() != 5 {
        return Err("usage: synthetic_dataset DIR N SEED [WIDTH HEIGHT]".into());
    }
    let n: usize = args[1]
        .parse()
        .map_err(|e| format!("N = {:?}: {e}", args[1]))?;
    let seed: u64 = args[2]
        .parse()
        .map_err(|e| format!("SEED = {:?}: {e}", args[2]))?;
    let (w, h) = if args.len() == 5 {
        (
            args[3]
                .parse()
                .map_err(|e| format!("WIDTH = {:?}: {e}", args[3]))?,
            args[4]
                .parse()
                .map_err(|e| format!("HEIGHT = {:?}: {e}", args[4]))?,
        )
    } else {
        (128, 96)
    };
    pvla_training::dataset::write_synthetic(std::path::Path::new(&args[0]), n, w, h, seed)?;
    println!("wrote {n} samples ({w}x{h}) to {}", args[0]);
    Ok(())
}
