/*
 * pvla_executor.h: the Pointing-VLA executor plugin ABI, version 3 (PVLA_EXECUTOR_ABI_VERSION).
 *
 * A plugin is a shared library (cc -shared -fPIC) that exports:
 *
 *     uint32_t pvla_executor_abi_version(void);            read first
 *     const PvlaExecutorVtable *pvla_executor_vtable(void); then this
 *
 * The host refuses a plugin whose pvla_executor_abi_version() differs from
 * PVLA_EXECUTOR_ABI_VERSION before touching anything else. The same library
 * may also export a world (pvla_world.h).
 *
 * Lifecycle: create(config) -> describe -> per episode: reset(episode), then
 * execute with step 0, 1, 2, ... The host applies each answer's commands to
 * the world and calls again with the robot's new state, until an answer says
 * "done": true. destroy ends the handle.
 *
 * Data: slot targets, grasps and images cross as the plain structs below.
 * Everything else (config, robot state, collision world, description,
 * episode, observation metadata, the step answered) crosses as
 * NUL-terminated UTF-8 JSON whose schema is the serde JSON of the
 * pvla_interface types; see docs/plugins.md. The description
 * JSON carries "schema_version": 2 (pvla_interface::EXECUTION_SCHEMA_VERSION).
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
 * This file is checked against the Rust definitions (crates/execution/src/abi.rs)
 * by crates/execution/tests/header.rs.
 */
#ifndef PVLA_EXECUTOR_H
#define PVLA_EXECUTOR_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define PVLA_EXECUTOR_ABI_VERSION 3u

/* Shared with pvla_world.h. */
#ifndef PVLA_STATUS_CODES
#define PVLA_STATUS_CODES
#define PVLA_STATUS_OK 0
#define PVLA_STATUS_INVALID_CONFIG 1
#define PVLA_STATUS_INVALID_REQUEST 2
#define PVLA_STATUS_INTERNAL 3
#endif

#define PVLA_KIND_POINT 0u
#define PVLA_KIND_HEATMAP 1u
#define PVLA_KIND_TRAJECTORY 2u

#define PVLA_GRASP_PERCEPTION 0u
#define PVLA_GRASP_SIMULATOR 1u

/* A parallel-jaw, top-down grasp in the robot frame. */
typedef struct PvlaGraspPose {
    double position[3];      /* pinch point, metres */
    double closing_axis[3];  /* unit, horizontal: (-sin yaw, cos yaw, 0) */
    double yaw;              /* radians about z, in (-pi/2, pi/2] */
    double object_width_m;   /* object width across the jaws */
    double opening_m;        /* how far to open before closing */
    double support_z;        /* height of the surface the object rests on */
    double surface_z;        /* height of the object's top near the pinch point */
    uint32_t source;         /* PVLA_GRASP_* */
    uint32_t has_object_centre; /* 1 when object_centre is set: the release puts it, not the pinch, over the PLACE point */
    double object_centre[2]; /* the held object's footprint centre (x, y), metres */
} PvlaGraspPose;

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
    const double *trajectory;    /* trajectory_len (x, y) pairs, interleaved, or NULL */
    size_t trajectory_len;       /* number of waypoints (pairs), not of doubles */
    uint32_t has_grasp;          /* 1 when grasp is set (slots described with "grasp": true) */
    PvlaGraspPose grasp;
} PvlaSlotTarget;

/* What the robot sees. */
typedef struct PvlaObservationView {
    const uint8_t *rgb;          /* width*height*3 bytes, row-major RGB */
    uint32_t width, height;
    const float *depth;          /* depth_width*depth_height metres, or NULL */
    uint32_t depth_width, depth_height;
    const char *meta_json;       /* {"camera":..,"robot":..,"instruction":..,"fields":..} */
} PvlaObservationView;

/* One execute call. */
typedef struct PvlaExecuteRequest {
    uint32_t step;               /* 0 on the first call of an episode */
    const PvlaSlotTarget *targets; /* in the contract's slot order */
    size_t target_count;
    const char *robot_json;      /* RobotState JSON (with end_effector when known) */
    const char *collision_json;  /* CollisionWorld JSON */
    const PvlaObservationView *observation; /* NULL when the request has none */
} PvlaExecuteRequest;

typedef struct PvlaExecutorVtable {
    /* config_json: the pipeline's [executor] config table as a JSON object. */
    int32_t (*create)(const char *config_json, void **executor_out, char **error_out);
    /* *out: ExecutorDescription JSON with "schema_version": 2. */
    int32_t (*describe)(void *executor, char **out);
    /* episode_json: EpisodeSpec JSON; *out: "{}" (any JSON object). */
    int32_t (*reset)(void *executor, const char *episode_json, char **out);
    /* *out: ExecuteStep JSON. Non-finite numbers must be refused with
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
