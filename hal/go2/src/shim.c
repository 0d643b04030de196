/* The narrow C surface doggy-go2 calls: topic creation from the idlc descriptors, reader and
 * writer with the QoS we want, take-one-valid-sample, the request/response samples of the
 * SDK's RPC (they hold a string and a sequence, so they are built and copied out here rather
 * than shared with Rust memory), and the generated layout for the Rust-side layout test. */
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>
#include "dds/dds.h"
#include "unitree_go.h"
#include "unitree_api.h"

enum {
  DOGGY_LOWCMD = 0,
  DOGGY_LOWSTATE = 1,
  DOGGY_WIRELESS = 2,
  DOGGY_REQUEST = 3,
  DOGGY_RESPONSE = 4
};

static const dds_topic_descriptor_t *descriptor(int kind)
{
  switch (kind) {
  case DOGGY_LOWCMD: return &unitree_go_msg_dds__LowCmd__desc;
  case DOGGY_LOWSTATE: return &unitree_go_msg_dds__LowState__desc;
  case DOGGY_WIRELESS: return &unitree_go_msg_dds__WirelessController__desc;
  case DOGGY_REQUEST: return &unitree_api_msg_dds__Request__desc;
  case DOGGY_RESPONSE: return &unitree_api_msg_dds__Response__desc;
  default: return NULL;
  }
}

dds_entity_t doggy_go2_topic(dds_entity_t participant, int kind, const char *name)
{
  const dds_topic_descriptor_t *d = descriptor(kind);
  if (d == NULL)
    return DDS_RETCODE_BAD_PARAMETER;
  return dds_create_topic(participant, d, name, NULL, NULL);
}

/* Best-effort reader keeping the newest `depth` samples: a late sample is worth nothing. */
dds_entity_t doggy_go2_reader(dds_entity_t participant, dds_entity_t topic, int32_t depth)
{
  dds_qos_t *qos = dds_create_qos();
  dds_qset_reliability(qos, DDS_RELIABILITY_BEST_EFFORT, 0);
  dds_qset_history(qos, DDS_HISTORY_KEEP_LAST, depth);
  dds_entity_t r = dds_create_reader(participant, topic, qos, NULL);
  dds_delete_qos(qos);
  return r;
}

/* The SDK's writer QoS (Cyclone's defaults: reliable, keep last 1, which never blocks). */
dds_entity_t doggy_go2_writer(dds_entity_t participant, dds_entity_t topic)
{
  return dds_create_writer(participant, topic, NULL, NULL);
}

/* Take one sample into caller memory (the types hold no pointers). 1: a valid sample,
 * 0: none, < 0: a DDS error. Invalid-data samples (disposals) are skipped. */
int32_t doggy_go2_take_one(dds_entity_t reader, void *sample)
{
  for (;;) {
    void *buf[1] = { sample };
    dds_sample_info_t info[1];
    dds_return_t n = dds_take(reader, buf, info, 1, 1);
    if (n <= 0)
      return n;
    if (info[0].valid_data)
      return 1;
  }
}

/* What the RPC calls exchange besides the text: identity, lease, policy, status. */
typedef struct doggy_go2_rpc_head {
  int64_t id;
  int64_t api_id;
  int64_t lease;
  int32_t priority;
  int32_t code;
  uint8_t noreply;
} doggy_go2_rpc_head;

/* Copy `src` into `dst` (capacity `cap` > 0, always NUL-terminated); the full length. */
static uint32_t copy_text(const char *src, char *dst, uint32_t cap)
{
  size_t n = src ? strlen(src) : 0;
  size_t k = n < (size_t)cap - 1 ? n : (size_t)cap - 1;
  if (k > 0)
    memcpy(dst, src, k);
  dst[k] = 0;
  return n > UINT32_MAX ? UINT32_MAX : (uint32_t)n;
}

/* Write a Request_ (empty binary) with header `h` and JSON `parameter`. */
int32_t doggy_go2_request_write(dds_entity_t writer, const doggy_go2_rpc_head *h, const char *parameter)
{
  unitree_api_msg_dds__Request_ r;
  memset(&r, 0, sizeof r);
  r.header.identity.id = h->id;
  r.header.identity.api_id = h->api_id;
  r.header.lease.id = h->lease;
  r.header.policy.priority = h->priority;
  r.header.policy.noreply = h->noreply != 0;
  r.parameter = (char *)parameter;
  return dds_write(writer, &r);
}

/* Write a Response_ (empty binary) with identity and status from `h` and text `data`. */
int32_t doggy_go2_response_write(dds_entity_t writer, const doggy_go2_rpc_head *h, const char *data)
{
  unitree_api_msg_dds__Response_ r;
  memset(&r, 0, sizeof r);
  r.header.identity.id = h->id;
  r.header.identity.api_id = h->api_id;
  r.header.status.code = h->code;
  r.data = (char *)data;
  return dds_write(writer, &r);
}

/* Take one valid Request_ (kind 3) or Response_ (kind 4) through a loan: its header into `h`,
 * its text into `text` (capacity `cap`, truncated, NUL-terminated; `*len` = full length),
 * its binary length into `*binary_len`. 1: a sample, 0: none, < 0: a DDS error. */
int32_t doggy_go2_rpc_take(dds_entity_t reader, int kind, doggy_go2_rpc_head *h, char *text,
                           uint32_t cap, uint32_t *len, uint32_t *binary_len)
{
  for (;;) {
    void *buf[1] = { NULL };
    dds_sample_info_t info[1];
    dds_return_t n = dds_take(reader, buf, info, 1, 1);
    if (n <= 0)
      return n;
    if (!info[0].valid_data) {
      dds_return_loan(reader, buf, n);
      continue;
    }
    memset(h, 0, sizeof *h);
    if (kind == DOGGY_REQUEST) {
      const unitree_api_msg_dds__Request_ *r = buf[0];
      h->id = r->header.identity.id;
      h->api_id = r->header.identity.api_id;
      h->lease = r->header.lease.id;
      h->priority = r->header.policy.priority;
      h->noreply = r->header.policy.noreply ? 1 : 0;
      *len = copy_text(r->parameter, text, cap);
      *binary_len = r->binary._length;
    } else {
      const unitree_api_msg_dds__Response_ *r = buf[0];
      h->id = r->header.identity.id;
      h->api_id = r->header.identity.api_id;
      h->code = r->header.status.code;
      *len = copy_text(r->data, text, cap);
      *binary_len = r->binary._length;
    }
    dds_return_loan(reader, buf, n);
    return 1;
  }
}

/* Number of matched publications of a reader (0 when nobody publishes), or < 0. */
int32_t doggy_go2_matched_publications(dds_entity_t reader)
{
  dds_subscription_matched_status_t st;
  dds_return_t rc = dds_get_subscription_matched_status(reader, &st);
  return rc < 0 ? rc : (int32_t)st.current_count;
}

/* Number of matched subscriptions of a writer, or < 0. */
int32_t doggy_go2_matched_subscriptions(dds_entity_t writer)
{
  dds_publication_matched_status_t st;
  dds_return_t rc = dds_get_publication_matched_status(writer, &st);
  return rc < 0 ? rc : (int32_t)st.current_count;
}

/* The generated layout, for the Rust layout test: sizeof, then offsets of chosen fields. */
#define OFF(T, f) offsetof(unitree_go_msg_dds__##T, f)
size_t doggy_go2_layout(int which)
{
  switch (which) {
  case 0: return sizeof(unitree_go_msg_dds__LowCmd_);
  case 1: return OFF(LowCmd_, bandwidth);
  case 2: return OFF(LowCmd_, motor_cmd);
  case 3: return OFF(LowCmd_, bms_cmd);
  case 4: return OFF(LowCmd_, wireless_remote);
  case 5: return OFF(LowCmd_, led);
  case 6: return OFF(LowCmd_, fan);
  case 7: return OFF(LowCmd_, gpio);
  case 8: return OFF(LowCmd_, reserve);
  case 9: return OFF(LowCmd_, crc);
  case 10: return sizeof(unitree_go_msg_dds__MotorCmd_);
  case 11: return OFF(MotorCmd_, q);
  case 12: return OFF(MotorCmd_, reserve);
  case 20: return sizeof(unitree_go_msg_dds__LowState_);
  case 21: return OFF(LowState_, imu_state);
  case 22: return OFF(LowState_, motor_state);
  case 23: return OFF(LowState_, bms_state);
  case 24: return OFF(LowState_, foot_force);
  case 25: return OFF(LowState_, foot_force_est);
  case 26: return OFF(LowState_, tick);
  case 27: return OFF(LowState_, wireless_remote);
  case 28: return OFF(LowState_, bit_flag);
  case 29: return OFF(LowState_, adc_reel);
  case 30: return OFF(LowState_, temperature_ntc1);
  case 31: return OFF(LowState_, power_v);
  case 32: return OFF(LowState_, fan_frequency);
  case 33: return OFF(LowState_, reserve);
  case 34: return OFF(LowState_, crc);
  case 35: return sizeof(unitree_go_msg_dds__MotorState_);
  case 36: return OFF(MotorState_, temperature);
  case 37: return OFF(MotorState_, lost);
  case 38: return sizeof(unitree_go_msg_dds__IMUState_);
  case 39: return OFF(IMUState_, temperature);
  case 40: return sizeof(unitree_go_msg_dds__BmsState_);
  case 41: return OFF(BmsState_, current);
  case 42: return OFF(BmsState_, cell_vol);
  case 50: return sizeof(unitree_go_msg_dds__WirelessController_);
  case 51: return OFF(WirelessController_, keys);
  case 60: return sizeof(doggy_go2_rpc_head);
  default: return (size_t)-1;
  }
}
