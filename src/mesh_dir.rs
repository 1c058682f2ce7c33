//! Reading a directory of OBJ/STL files into an object source (the I/O that `sim` leaves out).

use std::path::Path;

use anyhow::{Context, bail};
use h2r_sim::objects::{ObjectSource, SizeRange};

/// Every `.obj`/`.stl` file directly in `dir`, sorted by name so that object indices are
/// stable; a file that does not parse fails the whole load with its name.
pub fn load(dir: &Path, size: SizeRange) -> anyhow::Result<ObjectSource> {
    let mut names = Vec::new();
    for entry in
        std::fs::read_dir(dir).with_context(|| format!("reading mesh directory {}", dir.display()))?
    {
        let entry = entry.with_context(|| format!("reading mesh directory {}", dir.display()))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if h2r_sim::import::is_mesh_file(&name) && entry.path().is_file() {
            names.push(name);
        }
    }
    names.sort();
    if names.is_empty() {
        bail!("mesh directory {} holds no .obj or .stl files", dir.display());
    }
    let mut meshes = Vec::with_capacity(names.len());
    for name in names {
        let path = dir.join(&name);
        let bytes = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
        let mesh = h2r_sim::import::parse(&path.display().to_string(), &bytes)?;
        meshes.push(mesh);
    }
    Ok(ObjectSource::Meshes { meshes, size })
}

/// Parses `min,max` metres.
pub fn parse_size(s: &str) -> anyhow::Result<SizeRange> {
    let parts: Vec<&str> = s.split(',').collect();
    let [a, b] = parts.as_slice() else {
        bail!("--object-size '{s}': expected MIN,MAX in metres");
    };
    let min: f64 = a.trim().parse().with_context(|| format!("--object-size '{s}': '{a}' is not a number"))?;
    let max: f64 = b.trim().parse().with_context(|| format!("--object-size '{s}': '{b}' is not a number"))?;
    if !(min.is_finite() && max.is_finite() && min > 0.0 && max >= min) {
        bail!("--object-size '{s}': need 0 < MIN <= MAX");
    }
    Ok(SizeRange { min, max })
}
