# Example netplan configuration (Ubuntu / JetPack) for the Hokuyo UST-10LX's Ethernet
# link. Never applied automatically: review, adapt the interface name (ip link), then
#   sudo cp carctl-lidar.netplan.yaml /etc/netplan/60-carctl-lidar.yaml
#   sudo chmod 600 /etc/netplan/60-carctl-lidar.yaml && sudo netplan try
# The LiDAR is 192.168.0.10/24; no gateway, so Wi-Fi stays the default route.
network:
  version: 2
  ethernets:
    eth0:
      dhcp4: false
      dhcp6: false
      optional: true
      addresses: [192.168.0.15/24]
