-- aac_bridge.lua: adaptive control allocation bridge for ArduPilot (FRAME_CLASS 17).
--
-- Shipped with the adaptive-allocation companion; written into ArduPilot's scripts
-- directory by `companion bridge ardupilot --install DIR`, which fills in the frame's
-- nominal factor table below. Protocol and limits: docs/ardupilot_bridge.md.
--
-- At boot: add the motors, load the nominal table, Motors_dynamic:init(l).
-- Every tick (100 Hz): drain the MAVLink queue, accept the newest valid AAC_MIX table
-- (DEBUG_FLOAT_ARRAY #350), slew the loaded factors towards it, log each load, send one
-- AAC_SAMP sample; with no valid table for TIMEOUT_MS ramp back to nominal over RAMP_MS.
-- Everything runs under pcall: an error loads the complete nominal table.
--
-- Written for ArduPilot's Lua 5.3 with 32-bit integers and floats (LUA_32BITS) and for a
-- stock 64-bit Lua 5.3: times are handled as 32-bit words masked with MASK32.

local NOMINAL = nil -- @AAC_NOMINAL_TABLE@ (replaced by the install command)

local SCRIPT = "AAC"
local SEVERITY_ERROR, SEVERITY_WARNING, SEVERITY_INFO = 3, 4, 6
local TICK_MS = 10                 -- update period (100 Hz)
local MSGID_HEARTBEAT = 0
local MSGID_DEBUG_FLOAT_ARRAY = 350
local RX_IDS = 2                   -- mavlink:init limits: at most 25 each
local QUEUE_LENGTH = 25
local COMPANION_COMPID = 191       -- MAV_COMP_ID_ONBOARD_COMPUTER
local MAX_MOTORS = 12              -- AP_MOTORS_MAX_NUM_MOTORS
local TIMEOUT_MS = 1000            -- no valid table for this long: ramp back to nominal
local RAMP_MS = 1000               -- duration of that ramp
local MAX_AGE_US = 200000          -- a table computed from a sample older than this is refused
local SLEW_PER_S = 2.5             -- largest change of one factor per second while adapted
local MAX_DT_S = 0.1               -- slew step bound after a late tick
local TEXT_INTERVAL_MS = 1000      -- at most one refusal/error text per second (texts <= 50 characters)
local MASK32 = 0xFFFFFFFF          -- -1 under LUA_32BITS: then a no-op, as wanted
local DATA_SLOTS = 58
local PAYLOAD_LENGTH = 252         -- DEBUG_FLOAT_ARRAY: time_usec, array_id, name[10], data[58]
local PAYLOAD_FORMAT = "<I4I4I2c10" .. string.rep("f", DATA_SLOTS)
local MIX_NAME = "AAC_MIX\0\0\0"
local SAMPLE_NAME = "AAC_SAMP"
local STATE_NOMINAL, STATE_ADAPTED, STATE_RAMPING = 0, 1, 2
-- refusal reasons, logged in AACR.Why and counted in AAC_SAMP data[14]
local WHY_HEADER, WHY_COUNT, WHY_NONFINITE, WHY_RANGE, WHY_SEQ, WHY_TIME = 1, 2, 3, 4, 5, 6
local WHY_TEXT = {"malformed", "motor count", "non-finite", "out of range", "old sequence", "stale time"}
local NAN = 0.0 / 0.0
local HUGE = math.huge

local L = 0                        -- motor count
local N = 0                        -- factors in a table: 4 L (roll, pitch, yaw, throttle)
local nominal = {}                 -- flat: roll 1..L, pitch L+1..2L, yaw 2L+1..3L, throttle 3L+1..4L
local loaded = {}                  -- factors ArduPilot has now
local target = {}                  -- factors of the last accepted table
local ramp_from = {}
local nominal_table = nil          -- motor_factor_table() holding the nominal factors
local work_table = nil             -- motor_factor_table() filled for each load
local state = STATE_NOMINAL
local loaded_seq = 0               -- sequence number of the table in force (0 = nominal)
local last_seq = 0                 -- newest accepted sequence number; 0: none yet, any 1..65535 is taken
local last_valid_ms = 0
local ramp_start_ms = 0
local last_tick_ms = 0
local last_text_ms = 0
local micros_last = 0
local micros_high = 0
local refused = 0
local residual = 0.0
local channel = 0                  -- where samples go: the companion's channel once heard
local sample = {}

local function elapsed(now, before)
  return (now - before) & MASK32
end

local function say(severity, text, now_ms, throttled)
  if throttled then
    if elapsed(now_ms, last_text_ms) < TEXT_INTERVAL_MS then
      return
    end
    last_text_ms = now_ms
  end
  gcs:send_text(severity, SCRIPT .. ": " .. text)
end

local function fill(tbl, factors)
  for i = 1, L do
    local m = i - 1
    tbl:roll(m, factors[i])
    tbl:pitch(m, factors[L + i])
    tbl:yaw(m, factors[2 * L + i])
    tbl:throttle(m, factors[3 * L + i])
  end
end

local function log_load()
  logger:write("AACM", "Seq,St,Res,Rej", "HBfI", "----", "----", loaded_seq, state, residual, refused)
  for i = 1, L do
    logger:write("AACF", "Seq,Mot,R,P,Y,T", "HBffff", "------", "------", loaded_seq, i,
                 loaded[i], loaded[L + i], loaded[2 * L + i], loaded[3 * L + i])
  end
end

local function load()
  fill(work_table, loaded)
  Motors_dynamic:load_factors(work_table)
  log_load()
end

local function refuse(why, seq, now_ms)
  refused = refused + 1
  logger:write("AACR", "Seq,Why", "HB", "--", "--", seq, why)
  say(SEVERITY_WARNING, "refused table " .. tostring(seq) .. ": " .. WHY_TEXT[why], now_ms, true)
end

-- The mavlink_message_t from receive_chan in the layout of modules/MAVLink/mavlink_msgs.lua:
-- 291 bytes with a 1-byte sysid (payload from byte 13), or 298 bytes with a 4-byte sysid
-- (payload from byte 16). Returns payload length, component id, message id, payload offset.
local function header(msg)
  local size = #msg
  if size == 291 then
    local _, _, length, _, _, _, _, compid, msgid = string.unpack("<I2BBBBBBBI3", msg)
    return length, compid, msgid, 13
  elseif size >= 298 then
    local _, _, length, _, _, _, _, compid, msgid = string.unpack("<I2BBBBBI4BI3", msg)
    return length, compid, msgid, 16
  end
  return nil
end

-- Unpacked DEBUG_FLOAT_ARRAY: v[1] time low word, v[2] high word, v[3] array_id, v[4] name,
-- v[5 + k] = data[k]. Bytes past the payload length count as zero (MAVLink 2 truncation).
local function payload(msg, length, offset)
  if length > PAYLOAD_LENGTH then
    return nil
  end
  local bytes = string.sub(msg, offset, offset + length - 1) .. string.rep("\0", PAYLOAD_LENGTH - length)
  return {string.unpack(PAYLOAD_FORMAT, bytes)}
end

local function newer(seq, than)
  local ahead = (seq - than) % 65536
  return ahead >= 1 and ahead <= 32767
end

-- Cheap checks on one queued message; returns the unpacked table if it may be accepted.
local function screen(msg, chan, now_us, now_ms)
  local length, compid, msgid, offset = header(msg)
  if length == nil then
    refuse(WHY_HEADER, 0, now_ms)
    return nil
  end
  if msgid == MSGID_HEARTBEAT then
    if compid == COMPANION_COMPID then
      channel = chan
    end
    return nil
  end
  if msgid ~= MSGID_DEBUG_FLOAT_ARRAY then
    return nil
  end
  local v = payload(msg, length, offset)
  if v == nil then
    refuse(WHY_HEADER, 0, now_ms)
    return nil
  end
  if v[4] ~= MIX_NAME then
    return nil                     -- someone else's DEBUG_FLOAT_ARRAY
  end
  local seq = v[3]
  if v[5] ~= L then
    refuse(WHY_COUNT, seq, now_ms)
    return nil
  end
  if seq == 0 or (last_seq ~= 0 and not newer(seq, last_seq)) then
    refuse(WHY_SEQ, seq, now_ms)
    return nil
  end
  local age = elapsed(now_us, v[1])
  if age < 0 or age > MAX_AGE_US then
    refuse(WHY_TIME, seq, now_ms)
    return nil
  end
  channel = chan
  return v
end

-- Full check of the factors; returns a refusal reason or nil.
local function check_factors(v)
  for k = 6, 5 + 3 * L do
    local x = v[k]
    if not (x >= -1.0 and x <= 1.0) then
      if x ~= x or x == HUGE or x == -HUGE then
        return WHY_NONFINITE
      end
      return WHY_RANGE
    end
  end
  for k = 6 + 3 * L, 5 + N do
    local x = v[k]
    if not (x >= 0.0 and x <= 1.0) then
      if x ~= x or x == HUGE or x == -HUGE then
        return WHY_NONFINITE
      end
      return WHY_RANGE
    end
  end
  return nil
end

local function accept(v, now_ms)
  for k = 1, N do
    target[k] = v[5 + k]
  end
  last_seq = v[3]
  loaded_seq = last_seq
  last_valid_ms = now_ms
  if state ~= STATE_ADAPTED then
    state = STATE_ADAPTED
    say(SEVERITY_INFO, "table " .. tostring(last_seq) .. " accepted", now_ms, false)
  end
end

local function drain(now_us, now_ms)
  local best = nil
  for _ = 1, QUEUE_LENGTH do
    local msg, chan = mavlink:receive_chan()
    if msg == nil then
      break
    end
    local v = screen(msg, chan, now_us, now_ms)
    if v ~= nil and (best == nil or newer(v[3], best[3])) then
      best = v                     -- an older candidate in the same drain is superseded
    end
  end
  if best ~= nil then
    local why = check_factors(best)
    if why == nil then
      accept(best, now_ms)
    else
      refuse(why, best[3], now_ms)
    end
  end
end

-- Move the loaded factors towards the target by at most step each; returns true if any moved.
local function slew(step)
  local moved = false
  local largest = 0.0
  for k = 1, N do
    local gap = target[k] - loaded[k]
    if gap ~= 0.0 then
      moved = true
      if gap > step then
        loaded[k] = loaded[k] + step
        gap = gap - step
      elseif gap < -step then
        loaded[k] = loaded[k] - step
        gap = gap + step
      else
        loaded[k] = target[k]
        gap = 0.0
      end
      if gap < 0.0 then
        gap = -gap
      end
      if gap > largest then
        largest = gap
      end
    end
  end
  residual = largest
  return moved
end

local function back_to_nominal(now_ms)
  state = STATE_NOMINAL
  loaded_seq = 0
  last_seq = 0                     -- a restarted (or long silent) companion is accepted again
  residual = 0.0
  for k = 1, N do
    loaded[k] = nominal[k]
    target[k] = nominal[k]
  end
end

local function watchdog(now_ms)
  if state == STATE_ADAPTED and elapsed(now_ms, last_valid_ms) > TIMEOUT_MS then
    state = STATE_RAMPING
    ramp_start_ms = now_ms
    for k = 1, N do
      ramp_from[k] = loaded[k]
    end
    say(SEVERITY_WARNING, "no table " .. tostring(TIMEOUT_MS) .. " ms, to nominal in " .. tostring(RAMP_MS)
        .. " ms", now_ms, false)
  end
  if state ~= STATE_RAMPING then
    return false
  end
  local fraction = elapsed(now_ms, ramp_start_ms) / RAMP_MS
  if fraction >= 1.0 then
    back_to_nominal(now_ms)
    say(SEVERITY_INFO, "nominal factors restored", now_ms, false)
    return true
  end
  local largest = 0.0
  for k = 1, N do
    local from = ramp_from[k]
    local value = from + (nominal[k] - from) * fraction
    loaded[k] = value
    local gap = nominal[k] - value
    if gap < 0.0 then
      gap = -gap
    end
    if gap > largest then
      largest = gap
    end
  end
  residual = largest
  return true
end

local function send_sample(now_us)
  local low = now_us & MASK32
  if math.ult(low, micros_last) then
    micros_high = micros_high + 1
  end
  micros_last = low
  local gyro = ahrs:get_gyro()
  local accel = ahrs:get_accel()
  sample[1] = gyro:x()
  sample[2] = gyro:y()
  sample[3] = gyro:z()
  sample[4] = motors:get_roll() + motors:get_roll_ff()   -- what the mixer receives: P+I+D plus FF
  sample[5] = motors:get_pitch() + motors:get_pitch_ff()
  sample[6] = motors:get_yaw() + motors:get_yaw_ff()
  sample[7] = motors:get_throttle()
  sample[8] = loaded_seq
  sample[9] = state
  sample[10] = accel:z()
  sample[14] = residual
  sample[15] = refused
  mavlink:send_chan(channel, MSGID_DEBUG_FLOAT_ARRAY,
                    string.pack(PAYLOAD_FORMAT, low, micros_high, L, SAMPLE_NAME,
                                table.unpack(sample, 1, DATA_SLOTS)))
end

local function tick()
  local now_ms = millis():toint()
  local now_us = micros():toint()
  local dt_s = elapsed(now_ms, last_tick_ms) * 0.001
  last_tick_ms = now_ms
  if dt_s > MAX_DT_S then
    dt_s = MAX_DT_S
  end
  drain(now_us, now_ms)
  local changed
  if state == STATE_ADAPTED then
    changed = slew(SLEW_PER_S * dt_s)
    changed = watchdog(now_ms) or changed
  else
    changed = watchdog(now_ms)
  end
  if changed then
    load()
  end
  send_sample(now_us)
end

local function fail(err)
  local now_ms = millis():toint()
  back_to_nominal(now_ms)
  pcall(Motors_dynamic.load_factors, Motors_dynamic, nominal_table)
  say(SEVERITY_ERROR, "nominal after error: " .. tostring(err), now_ms, true)
end

local function update()
  local ok, err = pcall(tick)
  if not ok then
    fail(err)
  end
  return update, TICK_MS
end

local function boot()
  assert(NOMINAL ~= nil, "no nominal table: install with `companion bridge ardupilot --install DIR`")
  L = #NOMINAL.roll
  assert(L >= 1 and L <= MAX_MOTORS, "motor count " .. tostring(L) .. " outside 1.." .. tostring(MAX_MOTORS))
  N = 4 * L
  local columns = {NOMINAL.roll, NOMINAL.pitch, NOMINAL.yaw, NOMINAL.throttle}
  for c = 1, 4 do
    assert(#columns[c] == L, "nominal table: columns of different lengths")
    for i = 1, L do
      nominal[(c - 1) * L + i] = columns[c][i]
    end
  end
  for k = 1, N do
    loaded[k] = nominal[k]
    target[k] = nominal[k]
    ramp_from[k] = nominal[k]
  end
  for k = 1, DATA_SLOTS do
    sample[k] = 0.0
  end
  sample[11], sample[12], sample[13] = NAN, NAN, NAN  -- desired rates: no binding gives them
  for i = 1, L do
    Motors_dynamic:add_motor(i - 1, i)
  end
  nominal_table = motor_factor_table()
  fill(nominal_table, nominal)
  work_table = motor_factor_table()
  Motors_dynamic:load_factors(nominal_table)
  assert(Motors_dynamic:init(L), "Motors_dynamic:init failed: is FRAME_CLASS 17?")
  mavlink:init(RX_IDS, QUEUE_LENGTH)
  mavlink:register_rx_msgid(MSGID_DEBUG_FLOAT_ARRAY)
  mavlink:register_rx_msgid(MSGID_HEARTBEAT)
  last_tick_ms = millis():toint()
  last_text_ms = (last_tick_ms - TEXT_INTERVAL_MS) & MASK32
  gcs:send_text(SEVERITY_INFO, SCRIPT .. ": up, " .. tostring(L) .. " motors, nominal "
                .. tostring(NOMINAL.frame))
  log_load()
end

local ok, err = pcall(boot)
if not ok then
  gcs:send_text(SEVERITY_ERROR, SCRIPT .. ": not started: " .. tostring(err))
  return
end
return update, TICK_MS
