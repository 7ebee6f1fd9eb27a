/*
 * pvla_world.h: the Pointing-VLA world plugin ABI, version 1.
 *
 * A world (a simulator, a robot with its cameras) is a shared library that
 * exports:
 *
 *     uint32_t pvla_world_abi_version(void);          read first
 *     const PvlaWorldVtable *pvla_world_vtable(void); then this
 *
 * The host refuses a world whose pvla_world_abi_version() differs from
 * PVLA_WORLD_ABI_VERSION before touching anything else. The same library
 * may also export an executor (pvla_executor.h).
 *
 * Lifecycle: create(config) -> describe -> per episode: reset(episode) ->
 * any number of observe and apply(command) -> evaluate.
 *
 * JSON: the serde JSON of the pvla_interface types (WorldDescription with
 * "schema_version": 2, EpisodeSpec, Command, ApplyReport, Evaluation,
 * SceneBox, GraspPose); see docs/plugins.md.
 *
 * Ownership: as in pvla_executor.h: what the host passes in is the host's,
 * valid during the call; every string returned (including
 * PvlaObservationOut.meta_json) is the plugin's, released by the host with
 * free_string. The rgb and depth buffers of a PvlaObservationOut are the
 * world's and stay valid until the next call on the same handle.
 *
 * Status codes and threads: as in pvla_executor.h. collision_boxes and
 * grasp_hint answer PVLA_STATUS_INVALID_REQUEST with a message when the
 * world does not offer them.
 *
 * Checked against crates/execution/src/abi.rs by crates/execution/tests/header.rs.
 */
#ifndef PVLA_WORLD_H
#define PVLA_WORLD_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define PVLA_WORLD_ABI_VERSION 1u

/* Shared with pvla_executor.h. */
#ifndef PVLA_STATUS_CODES
#define PVLA_STATUS_CODES
#define PVLA_STATUS_OK 0
#define PVLA_STATUS_INVALID_CONFIG 1
#define PVLA_STATUS_INVALID_REQUEST 2
#define PVLA_STATUS_INTERNAL 3
#endif

/* An observation, filled in by reset and observe. */
typedef struct PvlaObservationOut {
    const uint8_t *rgb;          /* width*height*3 bytes, the world's buffer */
    uint32_t width, height;
    const float *depth;          /* depth_width*depth_height metres, or NULL */
    uint32_t depth_width, depth_height;
    char *meta_json;             /* {"camera":..,"robot":..,"instruction":..,"fields":..}, freed with free_string */
} PvlaObservationOut;

typedef struct PvlaWorldVtable {
    /* config_json: the pipeline's [world] config table as a JSON object. */
    int32_t (*create)(const char *config_json, void **world_out, char **error_out);
    /* *out: WorldDescription JSON with "schema_version": 2. */
    int32_t (*describe)(void *world, char **out);
    /* episode_json: EpisodeSpec JSON. On OK *obs is the first observation;
     * otherwise *error_out is the message. */
    int32_t (*reset)(void *world, const char *episode_json, PvlaObservationOut *obs, char **error_out);
    int32_t (*observe)(void *world, PvlaObservationOut *obs, char **error_out);
    /* command_json: Command JSON; *out: ApplyReport JSON. Non-finite numbers,
     * unaccepted command kinds and commands after the episode is over are
     * refused with PVLA_STATUS_INVALID_REQUEST. */
    int32_t (*apply)(void *world, const char *command_json, char **out);
    /* *out: Evaluation JSON. */
    int32_t (*evaluate)(void *world, char **out);
    /* *out: JSON array of SceneBox. */
    int32_t (*collision_boxes)(void *world, char **out);
    /* pick: robot-frame point (3 doubles); *out: GraspPose JSON. */
    int32_t (*grasp_hint)(void *world, const double pick[3], char **out);
    void (*destroy)(void *world);
    void (*free_string)(char *s);
} PvlaWorldVtable;

uint32_t pvla_world_abi_version(void);
const PvlaWorldVtable *pvla_world_vtable(void);

#ifdef __cplusplus
}
#endif

#endif /* PVLA_WORLD_H */
