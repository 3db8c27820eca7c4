//! Asking the default body for a person by description (`gender=0.2,height=0.8`): the
//! quadratic phenotype → shape-coefficient map the converter fitted over anny's
//! population (see `tools/build_default_body.py`).

use crate::body_model::BodyModel;
use crate::error::{BodyError, Result};

/// anny's six phenotypes, in the map's order.
pub const PHENOTYPES: [&str; 6] = ["gender", "age", "muscle", "weight", "height", "proportions"];
/// Terms of the quadratic features: 1, the six values, and their 21 products p_i p_j, i ≤ j.
pub const FEATURES: usize = 1 + 6 + 21;
/// anny's age units of 18 and 65 years, which our age 0 and 1 stand for.
const ADULT_AGE_RANGE: (f64, f64) = (0.770, 0.834);

/// Phenotype values, each in [0, 1]: gender 0 = male, 1 = female; age 0 = 18 years,
/// 1 = 65 years; the others from least to most. Unspecified values are 0.5.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phenotype(pub [f64; 6]);

impl Default for Phenotype {
    fn default() -> Self {
        Phenotype([0.5; 6])
    }
}

impl Phenotype {
    /// Parses `name=value,name=value` (names from [`PHENOTYPES`]).
    pub fn parse(spec: &str) -> Result<Self> {
        let mut values = Phenotype::default();
        for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (name, value) = item.split_once('=').ok_or_else(|| {
                BodyError::Invalid(format!("--phenotype: `{item}` is not name=value"))
            })?;
            let index = PHENOTYPES
                .iter()
                .position(|p| *p == name.trim())
                .ok_or_else(|| {
                    BodyError::Invalid(format!(
                        "--phenotype: unknown `{name}` (expected one of {})",
                        PHENOTYPES.join(", ")
                    ))
                })?;
            let v: f64 = value.trim().parse().map_err(|_| {
                BodyError::Invalid(format!(
                    "--phenotype: `{name}` value `{value}` is not a number"
                ))
            })?;
            if !(0.0..=1.0).contains(&v) {
                return Err(BodyError::Invalid(format!(
                    "--phenotype: `{name}` = {v} is outside [0, 1]"
                )));
            }
            values.0[index] = v;
        }
        Ok(values)
    }

    /// The values in anny's units (age mapped onto its adult range).
    fn anny_units(&self) -> [f64; 6] {
        let mut p = self.0;
        p[1] = ADULT_AGE_RANGE.0 + p[1] * (ADULT_AGE_RANGE.1 - ADULT_AGE_RANGE.0);
        p
    }

    /// The quadratic feature vector [1, p_0..p_5, p_i p_j (i ≤ j, row-major)].
    pub fn features(&self) -> [f64; FEATURES] {
        let p = self.anny_units();
        let mut f = [0.0; FEATURES];
        f[0] = 1.0;
        f[1..7].copy_from_slice(&p);
        let mut k = 7;
        for i in 0..6 {
            for j in i..6 {
                f[k] = p[i] * p[j];
                k += 1;
            }
        }
        f
    }
}

/// Shape coefficients of `phenotype` for a model that carries the map.
pub fn phenotype_betas(model: &BodyModel, phenotype: &Phenotype) -> Result<Vec<f32>> {
    let map = model.phenotype_to_betas.as_ref().ok_or_else(|| {
        BodyError::Invalid(format!(
            "{}: this body model has no phenotype map (only the default body has one)",
            model.source
        ))
    })?;
    let b = model.num_betas();
    let f = phenotype.features();
    Ok((0..b)
        .map(|j| (0..FEATURES).map(|i| f[i] * map[i * b + j]).sum::<f64>() as f32)
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_defaults_and_errors() {
        let p = Phenotype::parse("gender=0.2, height=0.8").unwrap();
        assert_eq!(p.0, [0.2, 0.5, 0.5, 0.5, 0.8, 0.5]);
        assert!(Phenotype::parse("height=2").is_err());
        assert!(Phenotype::parse("size=0.5")
            .unwrap_err()
            .to_string()
            .contains("size"));
        assert!(Phenotype::parse("height").is_err());
    }

    #[test]
    fn features_are_products_in_row_major_order() {
        let p = Phenotype([0.1, 0.0, 0.3, 0.4, 0.5, 0.6]);
        let f = p.features();
        let age = ADULT_AGE_RANGE.0;
        assert_eq!(f[0], 1.0);
        assert!((f[2] - age).abs() < 1e-12);
        assert!((f[7] - 0.01).abs() < 1e-12); // gender²
        assert!((f[8] - 0.1 * age).abs() < 1e-12); // gender·age
        assert!((f[27] - 0.36).abs() < 1e-12); // proportions²
    }
}
