//! Checks at the model's boundary that shapes alone do not catch
//! (`docs/models.md`, "Bad input"): non-finite input tensors, and weights
//! made for another input size (the attention grid is the only part of the
//! weights tied to the image size).

use crate::config::{BACKBONE_STRIDE, TcpConfig};
use crate::{Error, Result};
use std::path::Path;
use tch::{Kind, Tensor};

/// Fails with [`Error::Input`] naming `name` when `t` holds NaN or infinite
/// values (count and first flat index given). Non-float tensors pass.
pub fn check_finite(name: &'static str, t: &Tensor) -> Result<()> {
    if !t.is_floating_point() {
        return Ok(());
    }
    let bad = t.f_isfinite()?.f_logical_not()?;
    let n_bad = bad.f_sum(Kind::Int64)?.int64_value(&[]);
    if n_bad == 0 {
        return Ok(());
    }
    let n_nan = t.f_isnan()?.f_sum(Kind::Int64)?.int64_value(&[]);
    let first = bad.f_flatten(0, -1)?.f_nonzero()?.int64_value(&[0, 0]);
    Err(Error::Input {
        name,
        reason: format!(
            "{n_nan} NaN and {} infinite of {} values, the first at flat index {first}",
            n_bad - n_nan,
            t.numel()
        ),
    })
}

/// The state-dict keys whose shapes encode the attention grid
/// (`gh·gw` outputs).
pub const GRID_KEYS: [&str; 4] = [
    "init_att.2.weight",
    "init_att.2.bias",
    "wp_att.2.weight",
    "wp_att.2.bias",
];

/// The grids (`gh × gw`, `gh ≤ gw`: the joined camera image is wider than
/// tall) with `cells` cells, each with the image sizes that give it
/// (`(gh − 1)·32 < H ≤ gh·32`, likewise W), as text.
pub fn grids_for_cells(cells: i64) -> String {
    let s = BACKBONE_STRIDE;
    let side = |g: i64| {
        if g == 1 {
            format!("{s}")
        } else {
            format!("{}–{}", (g - 1) * s + 1, g * s)
        }
    };
    let mut out = Vec::new();
    for gh in 1..=cells {
        if gh * gh > cells {
            break;
        }
        if cells % gh == 0 {
            let gw = cells / gh;
            let reference = if (gh, gw) == (8, 29) {
                ", such as the reference's 256×900"
            } else {
                ""
            };
            out.push(format!(
                "{gh}×{gw} (image H {} × W {} px{reference})",
                side(gh),
                side(gw)
            ));
        }
    }
    out.join(", or ")
}

/// Turns a checkpoint mismatch that lies only in the attention-grid keys
/// ([`GRID_KEYS`]) into [`Error::WeightsInputSize`], which names the input
/// size the weights are for and the one `cfg` builds. Any other error is
/// returned unchanged.
pub fn explain_input_size(err: Error, cfg: &TcpConfig, path: &Path) -> Error {
    let Error::Core(bkd_core::Error::CheckpointMismatch {
        missing,
        unexpected,
        mis_shaped,
        ..
    }) = &err
    else {
        return err;
    };
    let only_grid = missing.is_empty()
        && unexpected.is_empty()
        && !mis_shaped.is_empty()
        && mis_shaped
            .iter()
            .all(|m| GRID_KEYS.contains(&m.key.as_str()));
    let Some(cells) = mis_shaped.first().and_then(|m| m.file.first().copied()) else {
        return err;
    };
    if !only_grid {
        return err;
    }
    let (gh, gw) = cfg.attention_grid();
    Error::WeightsInputSize {
        path: path.to_path_buf(),
        cells,
        grids: grids_for_cells(cells),
        height: cfg.image_height,
        width: cfg.image_width,
        grid: (gh, gw),
        source: Box::new(err),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_text() {
        assert_eq!(
            grids_for_cells(232),
            "1×232 (image H 32 × W 7393–7424 px), or 2×116 (image H 33–64 × W 3681–3712 px), \
             or 4×58 (image H 97–128 × W 1825–1856 px), or 8×29 (image H 225–256 × W 897–928 px, \
             such as the reference's 256×900)"
        );
        assert_eq!(
            grids_for_cells(6),
            "1×6 (image H 32 × W 161–192 px), or 2×3 (image H 33–64 × W 65–96 px)"
        );
    }

    #[test]
    fn finite_check_names_the_tensor() {
        check_finite("state", &Tensor::from_slice(&[1.0f32, 2.0])).unwrap();
        let e = check_finite(
            "state",
            &Tensor::from_slice(&[1.0f32, f32::NAN, f32::NEG_INFINITY]),
        )
        .unwrap_err()
        .to_string();
        assert_eq!(
            e,
            "TCP input 'state': 1 NaN and 1 infinite of 3 values, the first at flat index 1"
        );
    }
}
