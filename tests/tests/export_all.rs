//! Every style of the database, exported as the product exports it, passes the Khronos
//! glTF-Validator with zero errors; OBJ exports load in `tobj`.

use hairbrush_app::export::{style_mesh, write_meshes};
use hairbrush_core::db::{Curl, DEFAULT_SEED, Database};
use hairbrush_core::head::Head;
use hairbrush_tests::gltf::validate_gltf;

#[test]
fn every_style_exports_valid_glb_and_obj() {
    let head = Head::hm08().expect("head");
    let db = Database::generate(&head, DEFAULT_SEED).expect("db");
    let dir = std::env::temp_dir().join(format!("hairbrush-export-all-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut files = Vec::new();
    for (k, style) in db.styles.iter().enumerate() {
        // Cycle through variations and curl levels so that every kind of geometry is exported once.
        let variation = k % (style.n_variations() + 1);
        let curl = Curl::from_index(k % style.curliness_levels as usize).expect("level");
        let mesh = style_mesh(&head, style, variation, curl).expect("mesh");
        let with_head = k % 3 == 0;
        let path = dir.join(format!("{}.glb", style.id));
        write_meshes(&path, &mesh, with_head.then(|| head.mesh())).expect("writes");
        files.push(path);
        if k % 10 == 0 {
            let obj = dir.join(format!("{}.obj", style.id));
            write_meshes(&obj, &mesh, Some(head.mesh())).expect("writes obj");
            let (models, materials) =
                tobj::load_obj(&obj, &tobj::GPU_LOAD_OPTIONS).expect("tobj loads");
            assert_eq!(models.len(), 2);
            assert!(materials.expect("mtl loads").len() >= 2);
            let hair = &models[0].mesh;
            assert_eq!(
                hair.positions.len() / 3,
                mesh.positions.len(),
                "{}",
                style.id
            );
        }
    }
    let warnings = validate_gltf(&files);
    assert_eq!(warnings, 0, "the validator warned about exported files");
    let _ = std::fs::remove_dir_all(&dir);
}
