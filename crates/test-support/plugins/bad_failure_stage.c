/* A planner whose success path is clean but whose failure path answers a
 * stage the interface does not have ("reach"): it fails targets more than
 * 1 m in front of the robot, and every episode with {"always_fail": true}.
 * Its config refusals name the config, so the unknown-key case passes; only
 * the failure-path cases can catch it. */
#include <stdio.h>

#define PLUGIN_OWN_CREATE
#include "common.h"

static int32_t plugin_create(const char *config_json, void **executor_out, char **error_out) {
    int always_fail;
    if (strcmp(config_json, "{}") == 0) {
        always_fail = 0;
    } else if (strcmp(config_json, "{\"always_fail\":true}") == 0) {
        always_fail = 1;
    } else {
        size_t size = strlen(config_json) + 64;
        *error_out = malloc(size);
        if (*error_out != NULL) snprintf(*error_out, size, "unknown key or value in config %s", config_json);
        return PVLA_STATUS_INVALID_CONFIG;
    }
    int *state = malloc(sizeof *state);
    if (state == NULL) return PVLA_STATUS_INTERNAL;
    *state = always_fail;
    *executor_out = state;
    return PVLA_STATUS_OK;
}

DESCRIBE_NAMED("bad-failure-stage")

static int32_t plugin_execute(void *executor, const PvlaExecuteRequest *request, char **out) {
    int always_fail = *(int *)executor;
    if (always_fail || request->targets[0].position[0] > 1.0) {
        *out = copy_string("{\"done\":true,\"failure\":{\"stage\":\"reach\",\"reason\":\"out of reach\"}}");
    } else {
        *out = copy_string("{\"done\":true,\"commands\":[{\"type\":\"gripper\",\"action\":\"open\"}]}");
    }
    return PVLA_STATUS_OK;
}
