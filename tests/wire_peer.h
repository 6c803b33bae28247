// tests/wire_peer.h — raw connections to our daemons for hostile-sequence tests: a blocking
// socket that reads whole framed messages, and a client of this release's version after its HELLO.
#ifndef SHASTRA_TESTS_WIRE_PEER_H_
#define SHASTRA_TESTS_WIRE_PEER_H_

#include <catch2/catch.hpp>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cstdint>
#include <vector>

#include "xdr/messages.h"
#include "xdr/xdr.h"

namespace shastra::test {

// A TCP connection to 127.0.0.1:port (the test fails when there is none).
inline int ConnectLoopback(int port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  REQUIRE(::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0);
  return fd;
}

// A blocking client socket that reads whole framed messages.
class RawConn {
 public:
  explicit RawConn(int port) : fd_(ConnectLoopback(port)) {}
  ~RawConn() { ::close(fd_); }
  void Send(const std::vector<uint8_t>& body) {
    const auto rec = xdr::FrameRecord(body);
    REQUIRE(::send(fd_, rec.data(), rec.size(), MSG_NOSIGNAL) == static_cast<ssize_t>(rec.size()));
  }
  void SendRaw(const std::vector<uint8_t>& bytes) {
    REQUIRE(::send(fd_, bytes.data(), bytes.size(), MSG_NOSIGNAL) == static_cast<ssize_t>(bytes.size()));
  }
  // The next message body, or empty when the server closed the connection.
  std::vector<uint8_t> Receive() {
    xdr::RecordReader reader;
    uint8_t c;
    while (!reader.has_record()) {
      pollfd p{fd_, POLLIN, 0};
      if (::poll(&p, 1, 20000) <= 0 || ::recv(fd_, &c, 1, 0) != 1) return {};
      reader.Feed(&c, 1);
      REQUIRE(reader.status().ok());
    }
    return reader.TakeRecord();
  }

 private:
  int fd_ = -1;
};

inline xdr::Header HeaderOf(const std::vector<uint8_t>& body) {
  xdr::Decoder d(body.data(), body.size());
  xdr::Header h;
  REQUIRE(xdr::DecodeHeader(&d, &h));
  return h;
}

// The ERROR a reply carries (code 0 and "" when it is another message); a CELL_RESULT's pixels
// into *rgba when given.
inline xdr::Error ErrorOf(const std::vector<uint8_t>& reply, std::vector<uint8_t>* rgba = nullptr) {
  xdr::Decoder d(reply.data(), reply.size());
  xdr::Header h;
  REQUIRE(xdr::DecodeHeader(&d, &h));
  xdr::Error e;
  if (h.type == static_cast<uint32_t>(xdr::MsgType::kError)) {
    REQUIRE(xdr::DecodeError(&d, &e));
  } else if (rgba && h.type == static_cast<uint32_t>(xdr::MsgType::kCellResult)) {
    xdr::CellResult r;
    REQUIRE(xdr::DecodeCellResult(&d, &r));
    *rgba = std::move(r.rgba);
  }
  return e;
}

// A raw connection after its HELLO, at this release's version (xdr::kMaxVersion: the Encode*
// functions' default).
struct Peer {
  explicit Peer(int port) : conn(port) {
    conn.Send(xdr::EncodeHello({1, xdr::kMaxVersion, "client", "hostile"}, 1));
    REQUIRE(!conn.Receive().empty());
  }
  // The ERROR a request gets (code 0 and "" when the answer is something else).
  xdr::Error Ask(const xdr::CellRequest& m, uint32_t id, std::vector<uint8_t>* body = nullptr) {
    return AskBody(xdr::EncodeCellRequest(m, id), id, body);
  }
  // The same for any message.
  xdr::Error AskBody(const std::vector<uint8_t>& message, uint32_t id, std::vector<uint8_t>* body = nullptr) {
    conn.Send(message);
    std::vector<uint8_t> reply = conn.Receive();
    REQUIRE(!reply.empty());
    REQUIRE(HeaderOf(reply).request_id == id);
    xdr::Error e;
    xdr::Decoder d(reply.data(), reply.size());
    xdr::Header h;
    if (xdr::DecodeHeader(&d, &h) && h.type == static_cast<uint32_t>(xdr::MsgType::kError)) REQUIRE(xdr::DecodeError(&d, &e));
    if (body) *body = std::move(reply);
    return e;
  }
  RawConn conn;
};

}  // namespace shastra::test

#endif  // SHASTRA_TESTS_WIRE_PEER_H_
