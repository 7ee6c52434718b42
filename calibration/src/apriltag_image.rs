//! The cell pattern of an AprilTag, from the AprilTag library's own `apriltag_to_image` (the
//! Rust `apriltag` crate detects but does not draw).
#![allow(unsafe_code)]

use apriltag_sys as sys;

use crate::CalibrationError;

/// `(cells row by row (0 black, 255 white), total width, width at the border)` of tag `id`.
pub(crate) fn tag_cells(family: &str, id: u32) -> Result<(Vec<u8>, u32, u32), CalibrationError> {
    type Create = unsafe extern "C" fn() -> *mut sys::apriltag_family_t;
    type Destroy = unsafe extern "C" fn(*mut sys::apriltag_family_t);
    let (create, destroy): (Create, Destroy) = match family {
        "tag36h11" => (sys::tag36h11_create, sys::tag36h11_destroy),
        "tag25h9" => (sys::tag25h9_create, sys::tag25h9_destroy),
        "tag16h5" => (sys::tag16h5_create, sys::tag16h5_destroy),
        "tagStandard41h12" => (sys::tagStandard41h12_create, sys::tagStandard41h12_destroy),
        other => {
            return Err(CalibrationError::Vision {
                what: format!("AprilTag family {other}"),
                detail: "cannot draw this family".into(),
            });
        }
    };
    // SAFETY: the family is created and destroyed here and not shared; `apriltag_to_image`
    // returns a fresh image (checked for null) whose `width × height` bytes at `stride` we copy
    // before destroying it.
    unsafe {
        let fam = create();
        if fam.is_null() {
            return Err(CalibrationError::Vision {
                what: format!("AprilTag family {family}"),
                detail: "the library could not create it".into(),
            });
        }
        let (count, total, border) = ((*fam).ncodes, (*fam).total_width, (*fam).width_at_border);
        if id >= count {
            destroy(fam);
            return Err(CalibrationError::Vision {
                what: format!("AprilTag {family} id {id}"),
                detail: format!("the family has {count} tags"),
            });
        }
        let image = sys::apriltag_to_image(fam, id as i32);
        if image.is_null() {
            destroy(fam);
            return Err(CalibrationError::Vision {
                what: format!("AprilTag {family} id {id}"),
                detail: "the library could not draw it".into(),
            });
        }
        let (w, h, stride) = (
            (*image).width as usize,
            (*image).height as usize,
            (*image).stride as usize,
        );
        let mut cells = Vec::with_capacity(w * h);
        for row in 0..h {
            let line = std::slice::from_raw_parts((*image).buf.add(row * stride), w);
            cells.extend_from_slice(line);
        }
        sys::image_u8_destroy(image);
        destroy(fam);
        Ok((cells, total as u32, border as u32))
    }
}
