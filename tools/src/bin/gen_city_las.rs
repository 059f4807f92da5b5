//! Writes a synthetic city of any size as LAS or LAZ files, streaming (see
//! `citytile_tools::scale`).
//!
//! `gen_city_las OUT_DIR POINTS [--density D] [--laz] [--seed S]`

use anyhow::{bail, Context, Result};
use citytile_tools::scale::{write_city, Options};

fn parse() -> Result<Options> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: gen_city_las OUT_DIR POINTS [--density D] [--laz] [--seed S]";
    if a.len() < 2 {
        bail!(usage);
    }
    let mut o = Options {
        out: a[0].clone().into(),
        points: a[1]
            .replace('_', "")
            .parse()
            .with_context(|| format!("POINTS `{}`", a[1]))?,
        density: 10.0,
        laz: false,
        seed: 7,
    };
    let mut i = 2;
    while i < a.len() {
        match a[i].as_str() {
            "--laz" => o.laz = true,
            "--density" => {
                i += 1;
                o.density = a.get(i).context(usage)?.parse()?;
            }
            "--seed" => {
                i += 1;
                o.seed = a.get(i).context(usage)?.parse()?;
            }
            other => bail!("unknown argument `{other}`; {usage}"),
        }
        i += 1;
    }
    Ok(o)
}

fn main() -> Result<()> {
    let o = parse()?;
    let t = std::time::Instant::now();
    let w = write_city(&o)?;
    println!(
        "{} points, {} files, {} m × {} m, {:.1} s → {}",
        w.points,
        w.files,
        w.size,
        w.size,
        t.elapsed().as_secs_f64(),
        o.out.display()
    );
    Ok(())
}
