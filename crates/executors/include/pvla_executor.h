/*
 * pvla_executor.h: the Pointing-VLA executor plugin ABI, version 1.
 *
 * A plugin is a shared library (cc -shared -fPIC) that exports:
 *
 *     uint32_t pvla_executor_abi_version(void);            read first
 *     const PvlaExecutorVtable *pvla_executor_vtable(void); then this
 *
 * The host refuses a plugin whose pvla_executor_abi_version() differs from
 * PVLA_EXECUTOR_ABI_VERSION before touching anything else.
 *
 * Data: slot targets cross as the plain structs below. Everything else
 * (config, robot state, scene, description, episode, episode start, outcome)
 * crosses as NUL-terminated UTF-8 JSON whose schema is the serde JSON of the
 * pvla_contracts::execution types; see crates/executors/README.md.
 *
 * Ownership: every pointer the host passes in is owned by the host and valid
 * only during the call. Every string the plugin returns through an `out`
 * parameter is owned by the plugin and released by the host with the
 * vtable's free_string, never with the host's free().
 *
 * Status: every fallible function returns one of PVLA_STATUS_*. On
 * PVLA_STATUS_OK, *out is the result JSON (for create: *executor_out is the
 * handle); on any other status, *out (for create: *error_out) is a
 * plugin-allocated, human-readable error message, never NULL.
 *
 * Threads: a handle is used by one thread at a time but may move between
 * threads; distinct handles may be used concurrently, so global plugin state
 * must be thread-safe.
 *
 * This file is checked against the Rust definitions (crates/executors/src/abi.rs)
 * by crates/executors/tests/header.rs.
 */
#ifndef PVLA_EXECUTOR_H
#define PVLA_EXECUTOR_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define PVLA_EXECUTOR_ABI_VERSION 1u

#define PVLA_STATUS_OK 0
#define PVLA_STATUS_INVALID_CONFIG 1
#define PVLA_STATUS_INVALID_REQUEST 2
#define PVLA_STATUS_INTERNAL 3

#define PVLA_KIND_POINT 0u
#define PVLA_KIND_HEATMAP 1u
#define PVLA_KIND_TRAJECTORY 2u

/* One slot's target in the robot frame (base_link, metres, z up). */
typedef struct PvlaSlotTarget {
    const char *slot;            /* slot name, e.g. "pick" */
    const char *head;            /* head that produced it */
    uint32_t kind;               /* PVLA_KIND_*: what the head emitted */
    uint32_t has_orientation;    /* 1 when orientation_xyzw is set, else 0 */
    double position[3];          /* robot frame, metres */
    double orientation_xyzw[4];  /* unit quaternion xyzw, robot frame */
    double image_point[2];       /* normalized (x right, y down) in [0,1]^2 */
    const float *heatmap;        /* row-major height*width logits, or NULL */
    size_t heatmap_height;
    size_t heatmap_width;
    const double *trajectory;    /* trajectory_len interleaved (x, y), or NULL */
    size_t trajectory_len;
} PvlaSlotTarget;

/* One execute call, in the contract's slot order. */
typedef struct PvlaExecuteRequest {
    const PvlaSlotTarget *targets;
    size_t target_count;
    const char *robot_json;      /* RobotState JSON */
    const char *scene_json;      /* Scene JSON */
} PvlaExecuteRequest;

typedef struct PvlaExecutorVtable {
    /* config_json: the pipeline's [executor] config table as a JSON object. */
    int32_t (*create)(const char *config_json, void **executor_out, char **error_out);
    /* *out: ExecutorDescription JSON. */
    int32_t (*describe)(void *executor, char **out);
    /* episode_json: EpisodeSpec JSON; *out: EpisodeStart JSON. */
    int32_t (*reset)(void *executor, const char *episode_json, char **out);
    /* *out: ExecuteOutcome JSON. Non-finite numbers must be refused with
     * PVLA_STATUS_INVALID_REQUEST. */
    int32_t (*execute)(void *executor, const PvlaExecuteRequest *request, char **out);
    void (*destroy)(void *executor);
    /* Releases a string returned through an out parameter; NULL is ignored. */
    void (*free_string)(char *s);
} PvlaExecutorVtable;

uint32_t pvla_executor_abi_version(void);
const PvlaExecutorVtable *pvla_executor_vtable(void);

#ifdef __cplusplus
}
#endif

#endif /* PVLA_EXECUTOR_H */
