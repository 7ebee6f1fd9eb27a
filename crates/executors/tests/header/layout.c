/* Prints the layout of every struct and the value of every constant in
 * pvla_executor.h, one "name value" pair a line, for tests/header.rs to
 * compare with the Rust definitions. */
#include <stddef.h>
#include <stdio.h>

#include "pvla_executor.h"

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
static int32_t create(const char *c, void **e, char **o) { (void)c; (void)e; (void)o; return 0; }
static int32_t describe(void *e, char **o) { (void)e; (void)o; return 0; }
static int32_t reset(void *e, const char *j, char **o) { (void)e; (void)j; (void)o; return 0; }
static int32_t execute(void *e, const PvlaExecuteRequest *r, char **o) { (void)e; (void)r; (void)o; return 0; }
static void destroy(void *e) { (void)e; }
static void free_string(char *s) { (void)s; }

int main(void) {
    (void)SIGNATURES;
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
    SIZE(PvlaExecuteRequest);
    FIELD(PvlaExecuteRequest, targets);
    FIELD(PvlaExecuteRequest, target_count);
    FIELD(PvlaExecuteRequest, robot_json);
    FIELD(PvlaExecuteRequest, scene_json);
    SIZE(PvlaExecutorVtable);
    FIELD(PvlaExecutorVtable, create);
    FIELD(PvlaExecutorVtable, describe);
    FIELD(PvlaExecutorVtable, reset);
    FIELD(PvlaExecutorVtable, execute);
    FIELD(PvlaExecutorVtable, destroy);
    FIELD(PvlaExecutorVtable, free_string);
    CONSTANT(PVLA_EXECUTOR_ABI_VERSION);
    CONSTANT(PVLA_STATUS_OK);
    CONSTANT(PVLA_STATUS_INVALID_CONFIG);
    CONSTANT(PVLA_STATUS_INVALID_REQUEST);
    CONSTANT(PVLA_STATUS_INTERNAL);
    CONSTANT(PVLA_KIND_POINT);
    CONSTANT(PVLA_KIND_HEATMAP);
    CONSTANT(PVLA_KIND_TRAJECTORY);
    return 0;
}
