//! The C ABI of `csrc/process_group.cpp`. Tensors travel as `at::Tensor*` (tch's
//! `C_tensor` is one), so the shim works on the caller's own storage, in place.

use std::ffi::{c_char, c_int, c_void};
use torch_sys::C_tensor;

extern "C" {
    pub fn avatargen_pg_has_nccl() -> c_int;
    pub fn avatargen_pg_create(
        backend: *const c_char,
        master: *const c_char,
        port: c_int,
        rank: c_int,
        world: c_int,
        timeout_ms: i64,
        heartbeat_ms: i64,
        error: *mut c_char,
        capacity: usize,
    ) -> *mut c_void;
    pub fn avatargen_pg_destroy(group: *mut c_void);
    pub fn avatargen_pg_all_reduce_sum(
        group: *mut c_void,
        tensor: *mut C_tensor,
        error: *mut c_char,
        capacity: usize,
    ) -> c_int;
    pub fn avatargen_pg_broadcast(
        group: *mut c_void,
        tensor: *mut C_tensor,
        root: c_int,
        error: *mut c_char,
        capacity: usize,
    ) -> c_int;
    pub fn avatargen_pg_barrier(group: *mut c_void, error: *mut c_char, capacity: usize) -> c_int;
    pub fn avatargen_pg_store_set(
        group: *mut c_void,
        key: *const c_char,
        value: *const c_char,
        error: *mut c_char,
        capacity: usize,
    ) -> c_int;
    pub fn avatargen_pg_store_get(
        group: *mut c_void,
        key: *const c_char,
        bound_ms: i64,
        value: *mut c_char,
        value_capacity: usize,
        error: *mut c_char,
        capacity: usize,
    ) -> c_int;
}
