//! The paper's reported numbers (Park et al., Tables 2 and 3), to set beside ours.
//!
//! The paper evaluated on the real robot, 10 episodes for the bottle and the bowl and 11 for the
//! book; its noisy-input runs (values in parentheses there) are the bowl only, for Fingertip and
//! Ours, with σ = 1 mm on every dimension of the human hand.

/// One of the paper's rows: COM error (m) and orientation error (rad) over succeeded episodes,
/// the mean number of subtasks done (of 2), the success rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperRow {
    pub com_error: f64,
    pub orientation_error: f64,
    pub subtasks: f64,
    pub success_rate: f64,
}

const fn row(com_error: f64, orientation_error: f64, subtasks: f64, success_rate: f64) -> PaperRow {
    PaperRow {
        com_error,
        orientation_error,
        subtasks,
        success_rate,
    }
}

/// The paper's row for `task` ("bottle", "bowl", "book", "total") and `method` (ours:
/// "fingertip", "fingertip-midjoint", "learned"; the learned method on Ψ of one training seed,
/// "learned-seed-K", is set beside the paper's "Ours" too), with input noise `noise` (m): none
/// where the paper has no such row (another method, or a noise level it did not run).
pub fn reported(task: &str, method: &str, noise: f64) -> Option<PaperRow> {
    let method = if crate::learned::learned_seed(method).is_some() {
        "learned"
    } else {
        method
    };
    let noisy = if noise == 0.0 {
        false
    } else if (noise - 0.001).abs() < 1e-9 {
        true
    } else {
        return None;
    };
    Some(match (task, method, noisy) {
        ("bottle", "fingertip", false) => row(0.097, 0.31, 1.0, 0.2),
        ("bottle", "fingertip-midjoint", false) => row(0.085, 0.15, 0.6, 0.2),
        ("bottle", "learned", false) => row(0.050, 0.22, 1.7, 0.7),
        ("bowl", "fingertip", false) => row(0.051, 0.68, 1.4, 0.5),
        ("bowl", "fingertip", true) => row(0.052, 0.72, 1.1, 0.3),
        ("bowl", "fingertip-midjoint", false) => row(0.058, 0.72, 1.0, 0.2),
        ("bowl", "learned", false) => row(0.054, 0.57, 1.8, 0.8),
        ("bowl", "learned", true) => row(0.054, 0.49, 1.9, 0.9),
        ("book", "fingertip", false) => row(0.055, 0.24, 1.36, 0.45),
        ("book", "fingertip-midjoint", false) => row(0.062, 0.25, 1.36, 0.36),
        ("book", "learned", false) => row(0.052, 0.22, 1.08, 0.27),
        ("total", "fingertip", false) => row(0.067, 0.42, 1.26, 0.39),
        ("total", "fingertip-midjoint", false) => row(0.068, 0.39, 0.99, 0.25),
        ("total", "learned", false) => row(0.052, 0.34, 1.54, 0.59),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_rows_are_its_tables() {
        assert_eq!(
            reported("total", "learned", 0.0).map(|r| r.success_rate),
            Some(0.59)
        );
        assert_eq!(
            reported("bowl", "learned", 0.001).map(|r| r.subtasks),
            Some(1.9)
        );
        // The paper ran the noise on the bowl only, and no oracle at all.
        assert_eq!(reported("bottle", "learned", 0.001), None);
        assert_eq!(reported("bowl", "learned", 0.002), None);
        assert_eq!(reported("bottle", "oracle", 0.0), None);
        assert_eq!(reported("bowl", "fingertip", f64::NAN), None);
        // Each training seed's row of the learned method stands beside the paper's Ours.
        assert_eq!(
            reported("bowl", "learned-seed-2", 0.0).map(|r| r.success_rate),
            Some(0.8)
        );
        assert_eq!(reported("bowl", "learned-seed-x", 0.0), None);
    }
}
