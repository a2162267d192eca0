//! Reading and writing robomimic/MimicGen HDF5 files with a pure-Rust
//! HDF5 implementation.
//!
//! Writing goes to `<path>.tmp` and is renamed into place at the end, so a failed write never
//! leaves a half-written dataset. Images are stored chunked one frame per chunk with gzip, as
//! robomimic's conversion scripts do. Reading accepts what h5py writes (any chunking, gzip,
//! fixed- or variable-length strings in the masks) and checks every demo: `num_samples` and
//! every array's length agree, and actions and float observations are finite.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

use rust_hdf5::{H5Dataset, H5File};

use super::demo::{Array, ArrayData, Dataset, Demo};
use crate::error::{Error, Result};

fn err(path: &Path, reason: impl Into<String>) -> Error {
    Error::Dataset { path: path.to_path_buf(), reason: reason.into() }
}

/// Writes `dataset` to `path` atomically.
pub fn write(path: &Path, dataset: &Dataset) -> Result<()> {
    let tmp = PathBuf::from(format!("{}.tmp", path.display()));
    let h5 = |e: rust_hdf5::Hdf5Error| err(path, format!("writing: {e}"));
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        fs::create_dir_all(dir).map_err(|source| Error::Io { path: dir.into(), source })?;
    }
    let result = (|| -> Result<()> {
        let file = H5File::create(&tmp).map_err(h5)?;
        let data = file.create_group("data").map_err(h5)?;
        data.set_attr_numeric("total", &(dataset.total() as i64)).map_err(h5)?;
        data.set_attr_string("env_args", &dataset.env_args.to_string()).map_err(h5)?;
        for demo in &dataset.demos {
            let g = data.create_group(&demo.name).map_err(h5)?;
            g.set_attr_numeric("num_samples", &(demo.len() as i64)).map_err(h5)?;
            write_array(&g, "actions", &demo.actions).map_err(h5)?;
            if let Some(s) = &demo.states {
                write_array(&g, "states", s).map_err(h5)?;
            }
            let obs = g.create_group("obs").map_err(h5)?;
            for (k, a) in &demo.obs {
                write_array(&obs, k, a).map_err(h5)?;
            }
        }
        if !dataset.masks.is_empty() {
            let mask = file.create_group("mask").map_err(h5)?;
            for (name, demos) in &dataset.masks {
                let refs: Vec<&str> = demos.iter().map(String::as_str).collect();
                mask.write_vlen_strings(name, &refs).map_err(h5)?;
            }
        }
        file.close().map_err(h5)
    })();
    match result {
        Ok(()) => fs::rename(&tmp, path).map_err(|source| Error::Io { path: path.into(), source }),
        Err(e) => {
            let _ = fs::remove_file(&tmp);
            Err(e)
        }
    }
}

fn write_array(g: &rust_hdf5::H5Group, name: &str, a: &Array) -> rust_hdf5::Result<()> {
    match &a.data {
        ArrayData::F64(v) => g.new_dataset::<f64>().shape(&a.shape).create(name)?.write_raw(v),
        ArrayData::U8(v) => {
            let mut chunk = a.shape.clone();
            chunk[0] = 1;
            let ds = g.new_dataset::<u8>().shape(&a.shape).chunk(&chunk).deflate(4).create(name)?;
            ds.write_raw(v)
        }
    }
}

/// Reads and checks a robomimic/MimicGen file.
pub fn read(path: &Path) -> Result<Dataset> {
    if !path.exists() {
        return Err(err(path, "no such file"));
    }
    let file =
        H5File::open(path).map_err(|e| err(path, format!("not a readable HDF5 file: {e}")))?;
    let root = file.root_group();
    let data = root.group("data").map_err(|e| err(path, format!("no 'data' group: {e}")))?;
    let env_args = match data.attr_string("env_args") {
        Ok(s) => serde_json::from_str(&s)
            .map_err(|e| err(path, format!("data.attrs['env_args'] is not JSON: {e}")))?,
        Err(_) => serde_json::Value::Null,
    };
    let mut names = data.group_names().map_err(|e| err(path, format!("listing 'data': {e}")))?;
    names.sort_by_key(|n| {
        (n.trim_start_matches("demo_").parse::<u64>().unwrap_or(u64::MAX), n.clone())
    });
    let mut demos = Vec::with_capacity(names.len());
    for name in names {
        demos.push(read_demo(path, &file, &name)?);
    }
    if demos.is_empty() {
        return Err(err(path, "'data' holds no demos"));
    }
    let mut masks = BTreeMap::new();
    if let Ok(mask) = root.group("mask") {
        for name in mask.dataset_names().map_err(|e| err(path, format!("listing 'mask': {e}")))? {
            let key = format!("mask/{name}");
            let ds = file.dataset(&key).map_err(|e| err(path, format!("{key}: {e}")))?;
            let list = ds.read_strings().map_err(|e| err(path, format!("{key}: {e}")))?;
            masks.insert(name, list);
        }
    }
    Ok(Dataset { env_args, demos, masks })
}

fn read_demo(path: &Path, file: &H5File, name: &str) -> Result<Demo> {
    let at = |key: &str| format!("data/{name}/{key}");
    let g = file
        .root_group()
        .group("data")
        .and_then(|d| d.group(name))
        .map_err(|e| err(path, format!("data/{name}: {e}")))?;
    let actions = read_array(path, file, &at("actions"))?;
    let n = actions.len();
    if let Ok(a) = g.attr("num_samples") {
        if let Ok(v) = a.read_numeric_as::<i64>() {
            if v.first().is_some_and(|&m| m as usize != n) {
                return Err(err(
                    path,
                    format!("data/{name}: num_samples {} but actions has {n} steps", v[0]),
                ));
            }
        }
    }
    check_finite(path, &at("actions"), &actions)?;
    let states = match g.dataset_names().map(|d| d.contains(&"states".to_string())) {
        Ok(true) => Some(read_array(path, file, &at("states"))?),
        _ => None,
    };
    let obs_group =
        g.group("obs").map_err(|e| err(path, format!("data/{name}: no 'obs' group: {e}")))?;
    let mut obs = BTreeMap::new();
    for key in obs_group.dataset_names().map_err(|e| err(path, format!("data/{name}/obs: {e}")))? {
        let full = at(&format!("obs/{key}"));
        let a = read_array(path, file, &full)?;
        if a.len() != n {
            return Err(err(
                path,
                format!("{full}: {} steps but actions has {n} (inconsistent demo length)", a.len()),
            ));
        }
        check_finite(path, &full, &a)?;
        obs.insert(key, a);
    }
    if let Some(s) = &states {
        if s.len() != n {
            return Err(err(
                path,
                format!("{}: {} steps but actions has {n}", at("states"), s.len()),
            ));
        }
    }
    Ok(Demo { name: name.to_string(), actions, obs, states })
}

fn read_array(path: &Path, file: &H5File, key: &str) -> Result<Array> {
    let ds: H5Dataset =
        file.dataset(key).map_err(|e| err(path, format!("missing key {key}: {e}")))?;
    let shape = ds.shape();
    if shape.is_empty() {
        return Err(err(path, format!("{key}: a scalar, expected an array with a time axis")));
    }
    let bad = |e: rust_hdf5::Hdf5Error| err(path, format!("{key}: {e}"));
    let data = if ds.element_size() == 1 {
        ArrayData::U8(ds.read_raw::<u8>().map_err(bad)?)
    } else {
        ArrayData::F64(ds.read_numeric_as::<f64>().map_err(bad)?)
    };
    Ok(Array { shape, data })
}

fn check_finite(path: &Path, key: &str, a: &Array) -> Result<()> {
    if let Some(v) = a.as_f64() {
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            let row = a.row().max(1);
            return Err(err(
                path,
                format!("{key}: non-finite value {} at step {}, index {}", v[i], i / row, i % row),
            ));
        }
    }
    Ok(())
}
