//! Reading the mesh files the commands take: a PLY, a GLB or a 3D Tiles `tileset.json`.

use crate::mesh::Mesh;

/// Reads the mesh `citytile eval` compares: a triangle-mesh PLY, a GLB, or a 3D Tiles
/// `tileset.json` (by extension; see [`crate::glb::read`]). Errors name the file and what to give.
pub fn read_mesh_file(path: &std::path::Path) -> crate::Result<Mesh> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let (m, what) = match ext.as_str() {
        "glb" => (
            crate::glb::read::read_glb(path),
            "give a binary glTF (GLB) with triangles",
        ),
        "json" => (
            crate::glb::read::read_tileset(path),
            "give a 3D Tiles tileset.json whose leaves are GLB files",
        ),
        _ => (
            crate::mesh::ply::read_any(path),
            "give a triangle mesh PLY, a .glb or a tileset.json",
        ),
    };
    let m = m.map_err(|e| crate::Error::input(path, format!("{e}; {what}")))?;
    if m.faces.is_empty() {
        return Err(crate::Error::input(path, "the mesh has no faces"));
    }
    Ok(m)
}
