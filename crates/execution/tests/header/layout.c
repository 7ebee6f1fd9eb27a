/* Prints the layout of every struct and the value of every constant in
 * pvla_executor.h and pvla_world.h, one "name value" pair a line, for tests/header.rs to
 * compare with the Rust definitions. */
#include <stddef.h>
#include <stdio.h>

#include "pvla_executor.h"
#include "pvla_world.h"

#define SIZE(T) printf("sizeof(%s) %zu\nalignof(%s) %zu\n", #T, sizeof(T), #T, _Alignof(T))
#define FIELD(T, f) printf("offsetof(%s, %s) %zu\n", #T, #f, offsetof(T, f))
#define CONSTANT(c) printf("%s %lld\n", #c, (long long)(c))

/* Compiling these assignments checks each vtable entry's C signature. */
static int32_t create(const char *config_json, void **executor_out, char **error_out);
static int32_t describe(void *executor, char **out);
static int32_t reset(void *executor, const char *episode_json, char **out);
static int32_t execute(void *executor, const PvlaExecuteRequest *request, char **out);
static void destroy(void *executor);
static void free_string(char *s);
static const PvlaExecutorVtable SIGNATURES = {create, describe, reset, execute, destroy, free_string};
static int32_t world_reset(void *w, const char *episode_json, PvlaObservationOut *obs, char **error_out);
static int32_t world_observe(void *w, PvlaObservationOut *obs, char **error_out);
static int32_t world_apply(void *w, const char *command_json, char **out);
static int32_t world_grasp_hint(void *w, const double pick[3], char **out);
static const PvlaWorldVtable WORLD_SIGNATURES = {create, describe, world_reset, world_observe, world_apply,
                                                 describe, describe, world_grasp_hint, destroy, free_string};
static int32_t world_reset(void *w, const char *j, PvlaObservationOut *o, char **e) { (void)w; (void)j; (void)o; (void)e; return 0; }
static int32_t world_observe(void *w, PvlaObservationOut *o, char **e) { (void)w; (void)o; (void)e; return 0; }
static int32_t world_apply(void *w, const char *j, char **o) { (void)w; (void)j; (void)o; return 0; }
static int32_t world_grasp_hint(void *w, const double p[3], char **o) { (void)w; (void)p; (void)o; return 0; }
static int32_t create(const char *c, void **e, char **o) { (void)c; (void)e; (void)o; return 0; }
static int32_t describe(void *e, char **o) { (void)e; (void)o; return 0; }
static int32_t reset(void *e, const char *j, char **o) { (void)e; (void)j; (void)o; return 0; }
static int32_t execute(void *e, const PvlaExecuteRequest *r, char **o) { (void)e; (void)r; (void)o; return 0; }
static void destroy(void *e) { (void)e; }
static void free_string(char *s) { (void)s; }

int main(void) {
    (void)SIGNATURES;
    (void)WORLD_SIGNATURES;
    SIZE(PvlaSlotTarget);
    FIELD(PvlaSlotTarget, slot);
    FIELD(PvlaSlotTarget, head);
    FIELD(PvlaSlotTarget, kind);
    FIELD(PvlaSlotTarget, has_orientation);
    FIELD(PvlaSlotTarget, position);
    FIELD(PvlaSlotTarget, orientation_xyzw);
    FIELD(PvlaSlotTarget, image_point);
    FIELD(PvlaSlotTarget, heatmap);
    FIELD(PvlaSlotTarget, heatmap_height);
    FIELD(PvlaSlotTarget, heatmap_width);
    FIELD(PvlaSlotTarget, trajectory);
    FIELD(PvlaSlotTarget, trajectory_len);
    FIELD(PvlaSlotTarget, has_grasp);
    FIELD(PvlaSlotTarget, grasp);
    SIZE(PvlaGraspPose);
    FIELD(PvlaGraspPose, position);
    FIELD(PvlaGraspPose, closing_axis);
    FIELD(PvlaGraspPose, yaw);
    FIELD(PvlaGraspPose, object_width_m);
    FIELD(PvlaGraspPose, opening_m);
    FIELD(PvlaGraspPose, support_z);
    FIELD(PvlaGraspPose, surface_z);
    FIELD(PvlaGraspPose, source);
    FIELD(PvlaGraspPose, has_object_centre);
    FIELD(PvlaGraspPose, object_centre);
#define OBSERVATION(T) \
    SIZE(T); FIELD(T, rgb); FIELD(T, width); FIELD(T, height); FIELD(T, depth); \
    FIELD(T, depth_width); FIELD(T, depth_height); FIELD(T, meta_json)
    OBSERVATION(PvlaObservationView);
    OBSERVATION(PvlaObservationOut);
    SIZE(PvlaExecuteRequest);
    FIELD(PvlaExecuteRequest, step);
    FIELD(PvlaExecuteRequest, targets);
    FIELD(PvlaExecuteRequest, target_count);
    FIELD(PvlaExecuteRequest, robot_json);
    FIELD(PvlaExecuteRequest, collision_json);
    FIELD(PvlaExecuteRequest, observation);
    SIZE(PvlaWorldVtable);
    FIELD(PvlaWorldVtable, create);
    FIELD(PvlaWorldVtable, describe);
    FIELD(PvlaWorldVtable, reset);
    FIELD(PvlaWorldVtable, observe);
    FIELD(PvlaWorldVtable, apply);
    FIELD(PvlaWorldVtable, evaluate);
    FIELD(PvlaWorldVtable, collision_boxes);
    FIELD(PvlaWorldVtable, grasp_hint);
    FIELD(PvlaWorldVtable, destroy);
    FIELD(PvlaWorldVtable, free_string);
    SIZE(PvlaExecutorVtable);
    FIELD(PvlaExecutorVtable, create);
    FIELD(PvlaExecutorVtable, describe);
    FIELD(PvlaExecutorVtable, reset);
    FIELD(PvlaExecutorVtable, execute);
    FIELD(PvlaExecutorVtable, destroy);
    FIELD(PvlaExecutorVtable, free_string);
    CONSTANT(PVLA_EXECUTOR_ABI_VERSION);
    CONSTANT(PVLA_WORLD_ABI_VERSION);
    CONSTANT(PVLA_GRASP_PERCEPTION);
    CONSTANT(PVLA_GRASP_SIMULATOR);
    CONSTANT(PVLA_STATUS_OK);
    CONSTANT(PVLA_STATUS_INVALID_CONFIG);
    CONSTANT(PVLA_STATUS_INVALID_REQUEST);
    CONSTANT(PVLA_STATUS_INTERNAL);
    CONSTANT(PVLA_KIND_POINT);
    CONSTANT(PVLA_KIND_HEATMAP);
    CONSTANT(PVLA_KIND_TRAJECTORY);
    return 0;
}
